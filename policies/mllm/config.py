"""`MLLMConfig`: how to reach an OpenAI-compatible chat-completions server and
what to ask it. A frozen dataclass built with `envs.config.from_dict`, so an
unknown key, a wrong type or a bad choice is a one-line `ConfigError`.

The API key is never part of the configuration: only the *name* of the
environment variable that holds it (`api_key_env`). An unset or empty variable
sends no Authorization header (local vLLM / Ollama / LM Studio servers).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Mapping

from envs.config import ConfigError, check_range, from_dict

DEFAULT_CACHE_DIR = "~/.cache/sim-eval/mllm"
_NO_CACHE = ("", "none", "off", "false")


@dataclass(frozen=True)
class MLLMConfig:
    """Fields (all but `model` have defaults):

    - base_url: the API root, e.g. http://127.0.0.1:8000/v1 (vLLM),
      http://127.0.0.1:11434/v1 (Ollama), http://127.0.0.1:1234/v1 (LM Studio).
      Requests go to {base_url}/chat/completions, the health check to {base_url}/models.
    - model: the served model name (must be listed by GET {base_url}/models).
    - format: "bbox" or "polygon": which of the paper's two prompts is sent.
    - temperature: sampling temperature (the paper ran five temperatures).
    - max_tokens: completion budget.
    - timeout_s: per socket operation (connect, each read) of one attempt.
    - retries: extra attempts after the first on HTTP 429 / 5xx, timeouts and
      connection errors; waits backoff_s * 2**k (k = 0, 1, ...), capped by
      backoff_max_s; a Retry-After header on a 429/503 is honoured up to that cap.
    - max_concurrency: requests in flight at once from this policy (predict_batch
      runs that many in parallel; concurrent predict() callers are throttled).
    - resolution: (width, height) of the JPEG sent; the harness resizes frames to
      it and maps the answer's polygons back (paper: 1600x900).
    - jpeg_quality: 1-100.
    - image_detail: OpenAI's image_url "detail" (auto|low|high); None omits it.
    - coords: the coordinate space the model answers in: "pixel" (the paper's
      prompt: pixels of the sent image), "norm1000" (0-1000, e.g. Qwen2-VL
      grounding), "norm1" (0-1).
    - api_key_env: name of the environment variable with the API key.
    - cache_dir: response cache directory; "none" disables the cache.
    - health_check: whether `health_check()` queries GET /models (turn off for a
      server without that endpoint).
    - name: label of the policy in tables and rows (default "mllm:<model>:<format>").
    """

    model: str
    base_url: str = "https://api.openai.com/v1"
    format: Literal["bbox", "polygon"] = "bbox"
    temperature: float = 0.0
    max_tokens: int = 1024
    timeout_s: float = 60.0
    retries: int = 3
    backoff_s: float = 1.0
    backoff_max_s: float = 30.0
    max_concurrency: int = 4
    resolution: tuple[int, int] = (1600, 900)
    jpeg_quality: int = 90
    image_detail: Literal["auto", "low", "high"] | None = None
    coords: Literal["pixel", "norm1000", "norm1"] = "pixel"
    api_key_env: str = "OPENAI_API_KEY"
    cache_dir: str = DEFAULT_CACHE_DIR
    health_check: bool = True
    name: str | None = None

    def _validate(self, path: str) -> None:
        p = (lambda n: f"{path}.{n}" if path else n)
        if not self.model.strip():
            raise ConfigError(p("model"), "must be a non-empty model name")
        if not self.base_url.startswith(("http://", "https://")):
            raise ConfigError(p("base_url"), f"{self.base_url!r} must start with http:// or https://")
        check_range(path, "temperature", self.temperature, 0.0, 2.0)
        check_range(path, "max_tokens", self.max_tokens, 1, 1_000_000)
        check_range(path, "timeout_s", self.timeout_s, 1e-3, 3600.0)
        check_range(path, "retries", self.retries, 0, 20)
        check_range(path, "backoff_s", self.backoff_s, 0.0, 600.0)
        check_range(path, "backoff_max_s", self.backoff_max_s, 0.0, 3600.0)
        check_range(path, "max_concurrency", self.max_concurrency, 1, 256)
        check_range(path, "jpeg_quality", self.jpeg_quality, 1, 100)
        w, h = self.resolution
        if not (16 <= w <= 8192 and 16 <= h <= 8192):
            raise ConfigError(p("resolution"), f"{list(self.resolution)} is out of range; allowed: 16 to 8192 each")
        if not self.api_key_env.strip():
            raise ConfigError(p("api_key_env"), "must name an environment variable")

    @property
    def chat_url(self) -> str:
        return self.base_url.rstrip("/") + "/chat/completions"

    @property
    def models_url(self) -> str:
        return self.base_url.rstrip("/") + "/models"

    @property
    def cache_path(self) -> Path | None:
        if self.cache_dir.strip().lower() in _NO_CACHE:
            return None
        return Path(os.path.expanduser(self.cache_dir))

    @property
    def label(self) -> str:
        return self.name or f"mllm:{self.model}:{self.format}"

    def api_key(self) -> str | None:
        """The key from the environment (never stored in the config or written out)."""
        return os.environ.get(self.api_key_env) or None


_STR_FIELDS = ("model", "base_url", "api_key_env", "cache_dir", "name")


def _parse_resolution(v: Any) -> Any:
    if isinstance(v, str):
        parts = v.lower().replace(",", "x").split("x")
        if len(parts) != 2:
            raise ConfigError("resolution", f"{v!r}: expected WxH, e.g. 1600x900")
        try:
            return [int(parts[0]), int(parts[1])]
        except ValueError:
            raise ConfigError("resolution", f"{v!r}: expected WxH, e.g. 1600x900") from None
    return v


def config_from_options(options: Mapping[str, Any] | None) -> MLLMConfig:
    """An MLLMConfig from `--policy-opt KEY=VALUE` style options: `resolution`
    may be "WxH"; numbers given to text fields (model=4, name=7) are taken as text."""
    opts = dict(options or {})
    if "resolution" in opts:
        opts["resolution"] = _parse_resolution(opts["resolution"])
    for k in _STR_FIELDS:
        if k in opts and isinstance(opts[k], (int, float)) and not isinstance(opts[k], bool):
            opts[k] = str(opts[k])
    if "model" not in opts:
        raise ConfigError("mllm.model", "missing required option; pass --policy-opt model=NAME")
    try:
        return from_dict(MLLMConfig, opts)
    except ConfigError as exc:
        raise exc.prefixed("mllm") from None
