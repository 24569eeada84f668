"""`sim-eval correlate RUN...`: how well open-loop metrics predict closed-loop ones.

Runs are read from their directories (run.json + summary.json), paired by
policy (its name plus the options it was built with, so noisy oracles of
different settings stay apart), and for every open-loop metric against every
closed-loop metric the Spearman and Pearson correlations across policies are
reported with percentile bootstrap intervals (policies resampled with
replacement; resamples without spread in either metric are skipped).
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sim_eval.errors import UserError

OPEN_METRICS = ("msIoU", "P@0.2", "accuracy", "N-acc")
CLOSED_METRICS = ("goal_reach_rate", "decline_rate", "collision_rate")
OPEN_KIND, CLOSED_KIND = "open-loop", "closed-loop"
MIN_POLICIES = 3


@dataclass(frozen=True)
class RunPoint:
    """One run's summary metrics and the policy label it pairs by."""

    label: str
    kind: str
    path: str
    metrics: dict


@dataclass(frozen=True)
class PolicyPoint:
    label: str
    open: dict
    closed: dict


@dataclass(frozen=True)
class Correlation:
    open_metric: str
    closed_metric: str
    n: int
    spearman: float | None
    spearman_ci: tuple[float, float] | None
    pearson: float | None
    pearson_ci: tuple[float, float] | None


def policy_label(info: dict) -> str:
    """The policy name, with its non-default options (`name[k=v,...]`)."""
    ident = info.get("identity") or {}
    name = str(info.get("policy") or ident.get("policy") or "policy")
    opts = ((ident.get("policy_config") or {}).get("options") or {})
    set_opts = [f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in sorted(opts.items())
                if v not in (None, 0, 0.0, False, "")]
    return f"{name}[{','.join(set_opts)}]" if set_opts else name


def load_run(path: str | Path) -> RunPoint:
    p = Path(path)
    try:
        summary = json.loads((p / "summary.json").read_text())
    except (OSError, ValueError):
        raise UserError(f"{p}: not a run directory (no readable summary.json)") from None
    try:
        info = json.loads((p / "run.json").read_text())
    except (OSError, ValueError):
        info = {"policy": summary.get("policy")}
    kind = info.get("kind") or (CLOSED_KIND if "goal_reach_rate" in summary else OPEN_KIND)
    if kind not in (OPEN_KIND, CLOSED_KIND):
        raise UserError(f"{p}: run kind {kind!r} is neither {OPEN_KIND} nor {CLOSED_KIND}")
    keys = OPEN_METRICS if kind == OPEN_KIND else CLOSED_METRICS
    return RunPoint(policy_label(info), kind, str(p), {k: summary.get(k) for k in keys})


def pair_runs(runs: list[RunPoint]) -> list[PolicyPoint]:
    """One point per policy that has both an open-loop and a closed-loop run (two of a kind: an error)."""
    by: dict[str, dict[str, RunPoint]] = {}
    for r in runs:
        slot = by.setdefault(r.label, {})
        if r.kind in slot:
            raise UserError(f"policy {r.label}: two {r.kind} runs ({slot[r.kind].path} and {r.path}); give one")
        slot[r.kind] = r
    return [PolicyPoint(label, s[OPEN_KIND].metrics, s[CLOSED_KIND].metrics)
            for label, s in by.items() if OPEN_KIND in s and CLOSED_KIND in s]


def _ranks(x: np.ndarray) -> np.ndarray:
    """Ranks with ties averaged."""
    order = np.argsort(x, kind="mergesort")
    r = np.empty(len(x))
    r[order] = np.arange(len(x), dtype=float)
    for v in np.unique(x):
        tie = x == v
        if tie.sum() > 1:
            r[tie] = r[tie].mean()
    return r


def pearson(x, y) -> float | None:
    x, y = np.asarray(x, float), np.asarray(y, float)
    if len(x) < 2 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return None
    return float(np.clip(np.corrcoef(x, y)[0, 1], -1.0, 1.0))


def spearman(x, y) -> float | None:
    x, y = np.asarray(x, float), np.asarray(y, float)
    return pearson(_ranks(x), _ranks(y)) if len(x) >= 2 else None


def bootstrap_ci(x, y, fn, n: int = 2000, seed: int = 0, level: float = 0.95) -> tuple[float, float] | None:
    """Percentile interval of fn over resampled (x, y) pairs; None if too few resamples have spread."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    rng = np.random.default_rng(seed)
    vals = []
    for _ in range(n):
        i = rng.integers(len(x), size=len(x))
        v = fn(x[i], y[i])
        if v is not None:
            vals.append(v)
    if len(vals) < n // 10:
        return None
    a = (1 - level) / 2
    return float(np.quantile(vals, a)), float(np.quantile(vals, 1 - a))


def correlate(points: list[PolicyPoint], n_boot: int = 2000, seed: int = 0) -> list[Correlation]:
    out = []
    for om in OPEN_METRICS:
        for cm in CLOSED_METRICS:
            pts = [(p.open.get(om), p.closed.get(cm)) for p in points]
            pts = [(a, b) for a, b in pts if a is not None and b is not None]
            x, y = [a for a, _ in pts], [b for _, b in pts]
            out.append(Correlation(om, cm, len(pts), spearman(x, y), bootstrap_ci(x, y, spearman, n_boot, seed),
                                   pearson(x, y), bootstrap_ci(x, y, pearson, n_boot, seed)))
    return out


def fmt_corr(v) -> str:
    return "-" if v is None else f"{v:+.2f}"


def fmt_corr_ci(c) -> str:
    return "" if c is None else f" [{c[0]:+.2f}, {c[1]:+.2f}]"


def format_table(points: list[PolicyPoint], rows: list[Correlation]) -> str:
    lines = [f"{len(points)} policies: " + ", ".join(p.label for p in points),
             f"{'open-loop':10s} {'closed-loop':16s} {'n':>3s}  {'Spearman [95% CI]':24s} {'Pearson [95% CI]':24s}"]
    for c in rows:
        lines.append(f"{c.open_metric:10s} {c.closed_metric:16s} {c.n:>3d}  "
                     f"{(fmt_corr(c.spearman) + fmt_corr_ci(c.spearman_ci)):24s} {(fmt_corr(c.pearson) + fmt_corr_ci(c.pearson_ci)):24s}")
    return "\n".join(lines)


def as_json(points: list[PolicyPoint], rows: list[Correlation]) -> dict:
    return {"policies": [asdict(p) for p in points], "correlations": [asdict(c) for c in rows]}


def scatter_png(points: list[PolicyPoint], rows: list[Correlation], path: str | Path) -> Path:
    """A grid of scatter plots (open-loop metrics in columns, closed-loop ones in rows) written to `path`."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(scatter_png_bytes(points, rows))
    return out


def scatter_png_bytes(points: list[PolicyPoint], rows: list[Correlation]) -> bytes:
    """The scatter grid as PNG bytes (for the report, which inlines its images)."""
    import io
    import matplotlib
    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure
    fig = Figure(figsize=(2.6 * len(OPEN_METRICS) + 2.6, 2.3 * len(CLOSED_METRICS)), dpi=80)
    by = {(c.open_metric, c.closed_metric): c for c in rows}
    colours = [f"C{i % 10}" for i in range(len(points))]
    markers = "os^Dv<>P*X"
    for i, cm in enumerate(CLOSED_METRICS):
        for j, om in enumerate(OPEN_METRICS):
            ax = fig.add_subplot(len(CLOSED_METRICS), len(OPEN_METRICS), i * len(OPEN_METRICS) + j + 1)
            for k, p in enumerate(points):
                a, b = p.open.get(om), p.closed.get(cm)
                if a is not None and b is not None:
                    ax.scatter([a], [b], s=22, color=colours[k], marker=markers[(k // 10) % len(markers)],
                               label=p.label if (i, j) == (0, 0) else None)
            c = by[(om, cm)]
            ax.set_title(f"rho {fmt_corr(c.spearman)}  r {fmt_corr(c.pearson)}", fontsize=8)
            ax.set_xlim(-5, 105)
            ax.set_ylim(-5, 105)
            ax.set_xlabel(om, fontsize=8)
            ax.set_ylabel(cm, fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(True, lw=0.3, alpha=0.6)
    fig.legend(fontsize=7, frameon=False, loc="center right")
    fig.tight_layout(rect=(0, 0, len(OPEN_METRICS) * 2.6 / (len(OPEN_METRICS) * 2.6 + 2.6), 1))
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def run_correlate(dirs: list[str], plot: str | None = None, n_boot: int = 2000,
                  seed: int = 0) -> tuple[list[PolicyPoint], list[Correlation]]:
    points = pair_runs([load_run(d) for d in dirs])
    if len(points) < MIN_POLICIES:
        raise UserError(f"correlate needs at least {MIN_POLICIES} policies with both an open-loop and a "
                        f"closed-loop run; got {len(points)}")
    rows = correlate(points, n_boot, seed)
    if plot:
        scatter_png(points, rows, plot)
    return points, rows
