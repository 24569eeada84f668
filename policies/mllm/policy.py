"""`MLLMPolicy`: a vision-language model behind an OpenAI-compatible
chat-completions API as a grounding policy (the paper's GPT-4o / Gemini /
Qwen2-VL baselines, or any model served by vLLM, Ollama, LM Studio, ...).

Per call: the frame (resized to `resolution` by the harness, or here if it
comes at another size) is sent as a base64 JPEG with the paper's bbox or
polygon prompt and the instruction; the answer is parsed by the rules in
`policies.mllm.parse`; polygons come back in the observation's pixels.

Failure rule: `predict` never raises for anything the server does. A transport
failure after all retries (HTTP 429/5xx, timeout, connection refused or
dropped), a non-JSON or wrong-schema answer, an empty choice list, ... is
answered as no-target (exist_prob 0, no polygons) and recorded in
`Prediction.meta`; the run goes on. `health_check()` is what fails loudly,
once, before a run. Such an answer is not a silent success: it carries
`meta["policy_error"]` (timeout, connection, http_4xx, http_5xx, malformed,
invalid_prediction), so the harness records the row or frame as a failed
call (status policy_error), counts it in the summary, and a run in which
most calls failed exits non-zero (docs/runs.md).

`Prediction.meta` (copied into every open-loop row):
  mllm_status      ok | no_usable_region | not_json | bad_schema | empty_choices |
                   empty_content | bad_response | http_<code> | timeout | connection_error
  raw              the model's text (or the server's body / "" on transport failures)
  mllm_notes       what was repaired or dropped while parsing
  mllm_error       one-line error text for transport failures, else None
  mllm_cached      whether the answer came from the response cache
  mllm_latency_ms  latency of the API call (retries and waits included); for a
                   cached answer, the latency of the call that filled the cache
  mllm_attempts    HTTP attempts made (0 when cached)
  mllm_model, mllm_cache_key, mllm_image_sha256
The row's own `ms` (and so ms/sample) is the harness's wall time around
`predict`: a fresh call's latency, or the cache read on a cached rerun.

Closed loop: `sim-eval run --policy-timeout S` (default 30 s) bounds every
policy call from outside; keep timeout_s * (retries + 1) plus the backoff waits
below it, or a slow server turns into a policy_error row instead of a
recorded no-target answer.
"""
from __future__ import annotations

import base64
import hashlib
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Mapping

import cv2
import numpy as np

from envs.errors import InputError
from policies.base import Observation, Policy, Prediction, Requirements
from policies.mllm.cache import ResponseCache, cache_key
from policies.mllm.client import ChatClient, TransportError
from policies.mllm.config import MLLMConfig, config_from_options
from policies.mllm.parse import _no_target, parse_completion
from policies.mllm.prompts import build_messages, prompt_text


def encode_jpeg(rgb: np.ndarray, quality: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR),
                           [int(cv2.IMWRITE_JPEG_QUALITY), int(quality)])
    if not ok:
        raise ValueError("could not encode the frame as JPEG")
    return buf.tobytes()


def _model_listed(model: str, ids: list[str]) -> bool:
    """Exact id, or Ollama's implicit ':latest', or a 'models/<name>' style prefix."""
    return any(i == model or i == f"{model}:latest" or i.endswith("/" + model) for i in ids)


class MLLMPolicy(Policy):
    name = "mllm"

    def __init__(self, config: MLLMConfig | Mapping[str, Any] | None = None, **options):
        if isinstance(config, MLLMConfig):
            if options:
                raise InputError(f"mllm: give either a config or options, not both ({sorted(options)})")
            cfg = config
        else:
            cfg = config_from_options({**dict(config or {}), **options})
        self.cfg = cfg
        self.name = cfg.label
        self.requirements = Requirements(resolution=tuple(cfg.resolution))
        self._client = ChatClient(cfg.base_url, cfg.api_key(), cfg.timeout_s, cfg.retries, cfg.backoff_s,
                                  cfg.backoff_max_s, cfg.api_key_env)
        self._cache = ResponseCache(cfg.cache_path) if cfg.cache_path is not None else None
        self._slots = threading.BoundedSemaphore(cfg.max_concurrency)

    def __repr__(self) -> str:
        return f"MLLMPolicy(model={self.cfg.model!r}, base_url={self.cfg.base_url!r}, format={self.cfg.format!r})"

    def describe(self) -> dict:
        c = self.cfg
        return {**super().describe(), "model": c.model, "base_url": c.base_url, "format": c.format,
                "temperature": c.temperature, "resolution": list(c.resolution), "coords": c.coords}

    # -- health check ----------------------------------------------------------------------------------------
    def health_check(self) -> None:
        """GET {base_url}/models and check the model is listed; one-line ValueError otherwise."""
        if not self.cfg.health_check:
            return
        try:
            ids = self._client.list_models(timeout=min(self.cfg.timeout_s, 10.0))
        except TransportError as exc:
            raise InputError(f"mllm: server check failed: {exc.message}") from None
        if not _model_listed(self.cfg.model, ids):
            shown = ", ".join(ids[:12]) + (f", ... ({len(ids)} in all)" if len(ids) > 12 else "")
            raise InputError(f"mllm: model {self.cfg.model!r} is not served by {self.cfg.base_url}; "
                             f"available: {shown or 'none'}")

    # -- prediction --------------------------------------------------------------------------------------------
    def predict_batch(self, batch: list[Observation]) -> list[Prediction]:
        if len(batch) <= 1 or self.cfg.max_concurrency <= 1:
            return [self.predict(o) for o in batch]
        with ThreadPoolExecutor(max_workers=min(self.cfg.max_concurrency, len(batch))) as pool:
            return list(pool.map(self.predict, batch))

    def _predict(self, obs: Observation) -> Prediction:
        cfg = self.cfg
        if obs.rgb is None:
            raise ValueError("mllm policy needs an RGB frame")
        rgb = np.asarray(obs.rgb)
        H0, W0 = rgb.shape[:2]
        W, H = cfg.resolution
        if (W0, H0) != (W, H):
            rgb = cv2.resize(rgb, (W, H), interpolation=cv2.INTER_AREA)
        jpeg = encode_jpeg(rgb, cfg.jpeg_quality)
        image_sha = hashlib.sha256(jpeg).hexdigest()
        text = prompt_text(cfg.format, obs.instruction)
        key = cache_key(cfg.model, text, image_sha, cfg.temperature, cfg.max_tokens, cfg.image_detail)
        meta = {"mllm_model": cfg.model, "mllm_cache_key": key, "mllm_image_sha256": image_sha,
                "mllm_cached": False, "mllm_attempts": 0, "mllm_error": None, "mllm_latency_ms": None}
        rec = self._cache.get(key) if self._cache is not None else None
        if rec is not None:
            meta.update(mllm_cached=True, mllm_latency_ms=rec.get("latency_ms"))
            body, body_text = rec["response"], rec.get("response_text", "")
        else:
            url = "data:image/jpeg;base64," + base64.b64encode(jpeg).decode("ascii")
            messages = build_messages(cfg.format, obs.instruction, url, cfg.image_detail)
            payload = {"model": cfg.model, "messages": messages, "temperature": cfg.temperature,
                       "max_tokens": cfg.max_tokens}
            t0 = time.perf_counter()
            try:
                with self._slots:
                    resp = self._client.chat(payload)
            except TransportError as exc:
                pred, _, _ = _no_target(exc.status, exc.body, [])
                meta.update(mllm_error=exc.message, mllm_attempts=exc.attempts,
                            mllm_latency_ms=round((time.perf_counter() - t0) * 1000, 3),
                            policy_error=error_class(exc.status))
                pred.meta.update(meta)
                return pred
            body, body_text = resp.body, resp.text
            meta.update(mllm_attempts=resp.attempts, mllm_latency_ms=round(resp.latency_ms, 3))
            if self._cache is not None and _cacheable(body):
                try:
                    self._cache.put(key, {"request": {"model": cfg.model, "prompt": text, "image_sha256": image_sha,
                                                      "temperature": cfg.temperature, "max_tokens": cfg.max_tokens,
                                                      "image_detail": cfg.image_detail,
                                                      "resolution": list(cfg.resolution),
                                                      "jpeg_quality": cfg.jpeg_quality, "format": cfg.format},
                                          "response": body, "latency_ms": meta["mllm_latency_ms"],
                                          "created_unix": time.time()})
                except OSError as exc:
                    meta["mllm_cache_error"] = f"cache write failed: {exc}"
        pred, status, _ = parse_completion(body, body_text, cfg.format, W, H, cfg.coords)
        pred.meta.update(meta)
        if status != "ok":
            pred.meta["policy_error"] = error_class(status)
        if (W0, H0) != (W, H):
            pred = pred.scaled(W0 / W, H0 / H)
        return pred


def error_class(status: str) -> str:
    """The harness's reason class (sim_eval.failures) of an `mllm_status` that is not ok."""
    if status.startswith("http_"):
        code = status[5:]
        return "http_5xx" if code.startswith("5") else "http_4xx"
    if status == "timeout":
        return "timeout"
    if status == "connection_error":
        return "connection"
    if status == "no_usable_region":
        return "invalid_prediction"
    return "malformed"        # not_json, bad_schema, empty_choices, empty_content, bad_response


def _cacheable(body) -> bool:
    return isinstance(body, dict) and isinstance(body.get("choices"), list) and len(body["choices"]) > 0


def make_mllm(checkpoint: str | None = None, **options) -> MLLMPolicy:
    """Registry factory: `make_policy("mllm", model=..., base_url=..., format=...)`."""
    if checkpoint is not None:
        raise InputError(f"the mllm policy takes no checkpoint (got {checkpoint}); pass --policy-opt model=NAME")
    return MLLMPolicy(**options)
