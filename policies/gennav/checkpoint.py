"""Versioned GENNAV checkpoints with one-line errors.

A checkpoint is a torch file holding a dict:

    {"format": "sim-eval/gennav", "version": 1, "config": {...GennavConfig...},
     "state_dict": {...}, "meta": {...}}

Frozen packaged/external backbones (EfficientNet-Lite0, DINOv2 from a path)
are not stored: they are rebuilt from their package or path on load, so a
checkpoint holds only what was trained (a few MB).

Every failure to load is a `CheckpointError` (a ValueError) whose message is
one line naming the file and the problem: not found, unreadable/truncated, not
a GENNAV checkpoint, unsupported version, bad config, config mismatch with
what the caller expected, or weights that do not fit the architecture.
"""
from __future__ import annotations

import os
from pathlib import Path

import torch

from envs.errors import InputError
from envs.config import ConfigError
from policies.gennav.config import GennavConfig, config_from_dict, config_to_dict

FORMAT = "sim-eval/gennav"
VERSION = 1


class CheckpointError(InputError):
    """A GENNAV checkpoint cannot be used (message: one line, names the file)."""


def _trainable_state(model) -> dict:
    sd = model.state_dict()
    if model.frozen_backbone():
        sd = {k: v for k, v in sd.items() if not k.startswith("backbone.")}
    return {k: v.detach().clone() for k, v in sd.items()}


def save_checkpoint(path: str | Path, model, cfg: GennavConfig, meta: dict | None = None,
                    extra: dict | None = None) -> Path:
    """Write atomically (tmp file + rename), so an interrupted save never leaves a truncated file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = {"format": FORMAT, "version": VERSION, "config": config_to_dict(cfg),
            "state_dict": _trainable_state(model), "meta": dict(meta or {})}
    if extra:
        blob.update(extra)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(blob, tmp)
    os.replace(tmp, path)
    return path


def _first_diff(a, b, prefix=""):
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                return f"{prefix}{k}", a.get(k, "<absent>"), b.get(k, "<absent>")
            d = _first_diff(a[k], b[k], f"{prefix}{k}.")
            if d:
                return d
        return None
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        a, b = list(a), list(b)
    return None if a == b else (prefix.rstrip("."), a, b)


def read_checkpoint(path: str | Path, weights_only: bool = True) -> dict:
    p = Path(path)
    if not p.exists():
        raise CheckpointError(f"checkpoint {p}: file not found")
    if p.is_dir():
        raise CheckpointError(f"checkpoint {p}: is a directory, not a file")
    try:
        blob = torch.load(p, map_location="cpu", weights_only=weights_only)
    except Exception as exc:  # noqa: BLE001 - any failure here is an unreadable file
        why = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:160]
        raise CheckpointError(f"checkpoint {p}: unreadable (truncated or not a torch file): {why}") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        fmt = blob.get("format") if isinstance(blob, dict) else type(blob).__name__
        raise CheckpointError(f"checkpoint {p}: not a GENNAV checkpoint (format {fmt!r}, expected {FORMAT!r})")
    if blob.get("version") != VERSION:
        raise CheckpointError(f"checkpoint {p}: format version {blob.get('version')!r} is not supported "
                              f"(this code reads version {VERSION})")
    for key in ("config", "state_dict"):
        if not isinstance(blob.get(key), dict):
            raise CheckpointError(f"checkpoint {p}: missing or broken {key!r}")
    return blob


def checkpoint_config(blob: dict, path: str | Path) -> GennavConfig:
    try:
        return config_from_dict(blob["config"])
    except ConfigError as exc:
        raise CheckpointError(f"checkpoint {path}: incompatible config: {exc}") from None


def load_checkpoint(path: str | Path, expect: GennavConfig | None = None, model_overrides: dict | None = None):
    """(model in eval mode, config, meta). `expect`: the model config the caller
    needs; any difference is an error naming the first differing field."""
    from policies.gennav.model import Gennav
    blob = read_checkpoint(path)
    cfg = checkpoint_config(blob, path)
    if model_overrides:
        # inference-only switches (e.g. clip_to_road, an external backbone path) may be changed
        d = config_to_dict(cfg)
        allowed = {"clip_to_road", "depth_source", "road_source", "exist_threshold"}
        for k, v in model_overrides.items():
            if k == "backbone_path":
                d["model"]["backbone"]["path"] = v
            elif k == "text_path":
                d["model"]["text"]["path"] = v
            elif k in allowed:
                d["model"][k] = v
            else:
                raise CheckpointError(f"checkpoint {path}: option {k!r} cannot be changed at load time; "
                                      f"allowed: {', '.join(sorted(allowed | {'backbone_path', 'text_path'}))}")
        try:
            cfg = config_from_dict(d)
        except ConfigError as exc:
            raise CheckpointError(f"checkpoint {path}: bad override: {exc}") from None
    if expect is not None:   # inference-only settings may differ
        a, b = config_to_dict(cfg.model), config_to_dict(expect.model)
        for k in ("exist_threshold", "clip_to_road"):
            a.pop(k, None)
            b.pop(k, None)
        diff = _first_diff(a, b, "model.")
        if diff:
            raise CheckpointError(f"checkpoint {path}: config mismatch at {diff[0]}: checkpoint has {diff[1]!r}, "
                                  f"expected {diff[2]!r}")
    try:
        model = Gennav(cfg.model)
    except (OSError, ImportError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {path}: cannot build its model: {str(exc).splitlines()[0]}") from None
    sd = blob["state_dict"]
    own = model.state_dict()
    if model.frozen_backbone():
        own = {k: v for k, v in own.items() if not k.startswith("backbone.")}
    missing = [k for k in own if k not in sd]
    unexpected = [k for k in sd if k not in own]
    shapes = [k for k in own if k in sd and tuple(own[k].shape) != tuple(sd[k].shape)]
    if missing or unexpected or shapes:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing (e.g. {missing[0]})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected (e.g. {unexpected[0]})")
        if shapes:
            k = shapes[0]
            parts.append(f"shape of {k}: checkpoint {tuple(sd[k].shape)} vs model {tuple(own[k].shape)}")
        raise CheckpointError(f"checkpoint {path}: weights do not match the architecture: {'; '.join(parts)}")
    model.load_state_dict(sd, strict=False)
    model.eval()
    return model, cfg, dict(blob.get("meta") or {})
