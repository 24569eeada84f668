"""Response cache: content-addressed JSON files, written atomically.

Key = sha256 of the canonical JSON of the request's identity:
{model, prompt (the full text part, instruction included), image_sha256 (of
the exact JPEG bytes sent, so resolution and quality are in it), temperature,
max_tokens, image_detail}. The server URL is not part of the key: the same
model behind another server answers from the cache. Parsing settings (coords)
are not in the key either: cached answers are re-parsed on every read.

Only complete chat-completion answers (HTTP 200, JSON body, at least one
choice) are cached; transport failures, empty choice lists and non-JSON bodies
are not, so a rerun asks again. A corrupt or unreadable cache file is a miss
(and is overwritten). Files live at <dir>/<key[:2]>/<key>.json.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path


def cache_key(model: str, prompt: str, image_sha256: str, temperature: float, max_tokens: int | None = None,
              image_detail: str | None = None) -> str:
    ident = {"model": model, "prompt": prompt, "image_sha256": image_sha256, "temperature": float(temperature),
             "max_tokens": max_tokens, "image_detail": image_detail}
    blob = json.dumps(ident, sort_keys=True, ensure_ascii=False, separators=(",", ":"))
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()


class ResponseCache:
    def __init__(self, root: str | Path):
        self.root = Path(root)
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OSError(f"mllm cache_dir {str(self.root)!r} cannot be created: {exc.strerror or exc}") from None

    def path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.json"

    def get(self, key: str) -> dict | None:
        p = self.path(key)
        try:
            with open(p, encoding="utf-8") as fh:
                rec = json.load(fh)
        except (OSError, ValueError):
            return None
        if not isinstance(rec, dict) or rec.get("key") != key or "response" not in rec:
            return None
        return rec

    def put(self, key: str, record: dict) -> None:
        """Write atomically (temp file in the same directory, then rename)."""
        p = self.path(key)
        p.parent.mkdir(parents=True, exist_ok=True)
        rec = dict(record, key=key)
        fd, tmp = tempfile.mkstemp(prefix=f".{key[:8]}-", suffix=".tmp", dir=p.parent)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                json.dump(rec, fh, ensure_ascii=False, sort_keys=True)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, p)
        except BaseException:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            raise

    def __len__(self) -> int:
        return sum(1 for _ in self.root.glob("*/*.json"))
