"""`sim-eval stress`: the clean condition and each stress condition of a list,
one run each (out/runs/LABEL/), summed up in a robustness table.

Per condition: msIoU, accuracy, N-acc (open loop: per sample; closed loop:
per grounded frame), goal reach, declines, collisions (closed loop); the mean
over the stressed conditions; resilience = stressed / clean per metric (as
nuScenes-C's mRR; collisions, lower is better, get none). Written as
robustness.json and robustness.md; sim_eval.report.robustness draws it."""
from __future__ import annotations

import json
import re
from dataclasses import replace
from pathlib import Path

import numpy as np

from envs.families import get_family
from envs.render import Renderer
from sim_eval.closed_loop import LoopConfig
from sim_eval.errors import UserError
from sim_eval.eval_data import eval_samples
from sim_eval.open_loop import evaluate
from sim_eval.metrics import summarize
from sim_eval.report.robustness import write_report
from sim_eval.run import load_episodes, run_suite
from sim_eval.runid import check_out
from sim_eval.runlog import write_json
from sim_eval.stress.apply import check_open_loop
from sim_eval.stress.camera import episode_camera
from sim_eval.stress.conditions import Stress, default_conditions
from sim_eval.stress.decoy import decoy_frame_fn
from sim_eval.suites import suite_path

OPEN_METRICS = ("msIoU", "accuracy", "N-acc")
CLOSED_METRICS = ("msIoU", "accuracy", "N-acc", "goal_reach", "declines", "collisions")
LOWER_IS_BETTER = ("collisions",)
TABLE_FILE, MARKDOWN_FILE = "robustness.json", "robustness.md"


def run_dir_name(stress: Stress) -> str:
    return re.sub(r"[^A-Za-z0-9_.+-]", "_", stress.label.replace(":", "-"))


def _frame_metrics(rows: list[dict]) -> dict:
    """msIoU, accuracy and N-acc over the grounded frames of closed-loop rows."""
    frames = [{"gt_exists": f["gt_type"] != "no-target", "pred_exists": f["pred_exists"], "iou": f["iou"],
               "intersection": f["intersection"], "union": f["union"], "type": f["gt_type"],
               "distance_m": f.get("distance_m"), "ms": f.get("ms"), "invalid": f.get("invalid", 0)}
              for r in rows for f in r.get("frames", [])]
    s = summarize(frames) if frames else {}
    return {k: s.get(k) for k in ("msIoU", "accuracy", "N-acc")}


def closed_metrics(summary: dict, rows: list[dict]) -> dict:
    return {**_frame_metrics(rows), "goal_reach": summary.get("goal_reach_rate"),
            "declines": summary.get("decline_rate"), "collisions": summary.get("collision_rate")}


def open_metrics(summary: dict) -> dict:
    return {k: summary.get(k) for k in OPEN_METRICS}


def resilience(metrics: dict, clean: dict) -> dict:
    """stressed / clean per metric (None where clean is 0 or missing, or lower is better)."""
    out = {}
    for k, v in metrics.items():
        c = clean.get(k)
        out[k] = None if k in LOWER_IS_BETTER or v is None or not c else round(v / c, 4)
    return out


def _mean(values) -> float | None:
    vals = [v for v in values if v is not None]
    return None if not vals else round(float(np.mean(vals)), 4)


def build_table(kind: str, entries: list[tuple[Stress, dict, str]], info: dict) -> dict:
    """The robustness table from (condition, metrics, run dir) with clean first."""
    names = CLOSED_METRICS if kind == "closed-loop" else OPEN_METRICS
    clean = entries[0][1]
    rows = []
    for st, m, d in entries:
        c = st.conditions[0] if len(st.conditions) == 1 else None
        rows.append({"condition": st.label, "name": c.name if c else ("clean" if not st else st.label),
                     "severity": c.severity if c else None,
                     "kind": "clean" if not st else (c.kind if c else "combined"),
                     "metrics": {k: m.get(k) for k in names}, "resilience": resilience({k: m.get(k) for k in names},
                                                                                     clean),
                     "run": d})
    stressed = rows[1:]
    mean = {k: _mean(r["metrics"][k] for r in stressed) for k in names}
    mean_res = {k: _mean(r["resilience"][k] for r in stressed) for k in names}
    primary = "goal_reach" if kind == "closed-loop" else "msIoU"
    return {"kind": kind, **info, "metrics": list(names), "primary": primary, "conditions": rows,
            "mean": mean, "mean_resilience": mean_res, "mRR": mean_res.get(primary)}


def _f(v, pct: bool = True) -> str:
    return "-" if v is None else (f"{v:.1f}" if pct else f"{v:.2f}")


def format_markdown(table: dict) -> str:
    names = table["metrics"]
    head = "| condition | " + " | ".join(names) + " | " + " | ".join(f"{n} RR" for n in names
                                                                       if n not in LOWER_IS_BETTER) + " |"
    lines = [f"# Robustness: {table.get('policy')} ({table['kind']}, {table.get('source')})", "",
             f"mRR ({table['primary']}): {_f(table['mRR'], False)}", "", head,
             "|" + "---|" * (1 + len(names) + len([n for n in names if n not in LOWER_IS_BETTER]))]

    def line(label, m, r):
        return (f"| {label} | " + " | ".join(_f(m.get(n)) for n in names) + " | "
                + " | ".join(_f(r.get(n), False) for n in names if n not in LOWER_IS_BETTER) + " |")
    for row in table["conditions"]:
        lines.append(line(row["condition"], row["metrics"], row["resilience"]))
    lines.append(line("**mean (stressed)**", table["mean"], table["mean_resilience"]))
    return "\n".join(lines) + "\n"


def _rows(run_dir: Path) -> list[dict]:
    p = run_dir / "results.jsonl"
    return [json.loads(x) for x in p.read_text().splitlines() if x.strip()] if p.exists() else []


def run_stress(policy, out_dir, conditions: list[Stress] | None = None, *, suite: str | None = None,
               episodes: int | None = None, cfg: LoopConfig | None = None, split: str | None = None,
               n: int | None = None, seed: int = 0, resolution: str | None = None, resume: bool = False,
               quiet: bool = False, log=None) -> dict:
    """Clean + each condition on `policy` (one object, built once): closed loop
    on `suite`, or open loop on `split`. Writes the table, its markdown and the
    report; returns the table."""
    if (suite is None) == (split is None):
        raise UserError("stress: give exactly one of --suite S (closed loop) or --split S (open loop)")
    closed = suite is not None
    conds = list(conditions) if conditions else default_conditions(closed)
    if not closed:
        for st in conds:
            check_open_loop(st)
    out = check_out(out_dir)
    entries = []
    specs = None
    if closed:
        specs = load_episodes(suite_path(suite), episodes)
    cfg = cfg or LoopConfig()
    for st in [Stress()] + [c for c in conds if c]:
        d = out / "runs" / run_dir_name(st)
        if log:
            log(f"stress: {st.label} -> {d}")
        if closed:
            s = run_suite(specs, policy, d, resume=resume, cfg=replace(cfg, stress=st.labels), quiet=True,
                          suite=suite)
            m = closed_metrics(s, _rows(d))
        else:
            samples, total = eval_samples(split=split, n=n, seed=seed, resolution=resolution, stress=st.labels)
            s = evaluate(policy, samples, d, resume=resume, total=total, quiet=True, stress=st.labels)
            m = open_metrics(s)
        entries.append((st, m, str(d.relative_to(out))))
    info = {"policy": policy.name, "source": suite if closed else f"{split} n={n} seed={seed}",
            "episodes" if closed else "n": len(specs) if closed else n}
    table = build_table("closed-loop" if closed else "open-loop", entries, info)
    write_json(out / TABLE_FILE, table)
    (out / MARKDOWN_FILE).write_text(format_markdown(table))
    table["report"] = str(write_report(out, table, gallery_frame(specs, cfg, split, seed, resolution),
                                       [Stress()] + conds))
    write_json(out / TABLE_FILE, table)
    return table


def gallery_frame(specs, cfg: LoopConfig, split, seed, resolution) -> tuple:
    """(rgb, depth, road, instruction, key, other rgb[, remount]) the gallery
    shows under each condition: the first episode's start frame (other: its
    decoy episode's; remount: it re-rendered under camera_mount's drawn
    camera), or the split's first sample (other: the second's)."""
    if specs:
        spec = specs[0]
        cam = spec.camera if not (cfg.camera_width and cfg.camera_height) else \
            replace(spec.camera, width=cfg.camera_width, height=cfg.camera_height)
        spec = replace(spec, camera=cam)
        scene = get_family(spec.family).build_scene(spec)
        f = Renderer(cam, appearance=spec.appearance).render(scene, tuple(scene.ego_start), [])

        def remount(stress):                      # camera_mount: the start frame through the drawn camera
            g = Renderer(episode_camera(spec, stress).camera, appearance=spec.appearance).render(
                scene, tuple(scene.ego_start), [])
            return g.rgb.copy(), g.depth.copy(), g.road.copy()
        return (f.rgb.copy(), f.depth.copy(), f.road.copy(), spec.instruction, spec.id, decoy_frame_fn(spec)(),
                remount)
    first, *rest = list(eval_samples(split=split, n=2, seed=seed, resolution=resolution)[0])

    def remount_sample(stress):                   # camera_mount: the first sample through its drawn camera
        s = next(eval_samples(split=split, n=1, seed=seed, resolution=resolution, stress=stress)[0])
        return s.rgb, s.depth, s.road
    return (first.rgb, first.depth, first.road, first.instruction, first.id, (rest[0] if rest else first).rgb,
            remount_sample)
