"""Matplotlib charts of run summaries (PNG bytes, rendered with Agg)."""
from __future__ import annotations

import io

from sim_eval.report.topdown import RUN_COLORS

OUTCOME_COLORS = {"success": "#2ca02c", "declined": "#98df8a", "wrong_stop": "#ff7f0e", "missed": "#ffbb78",
                  "false_stop": "#d62728", "collision": "#8c1c13", "offroad": "#9467bd", "timeout": "#7f7f7f",
                  "policy_error": "#000000", "sim_error": "#444444"}


def _figure(w: float = 6.4, h: float = 3.0, dpi: int = 80):
    import matplotlib
    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure
    return Figure(figsize=(w, h), dpi=dpi)


def _png(fig) -> bytes:
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def grouped_bars(groups: list[str], series: list[tuple[str, list]], title: str, ylabel: str = "%",
                 ymax: float | None = 100.0) -> bytes:
    """Bars per group (x) and series (runs); None values are drawn as 'n/a'."""
    fig = _figure(max(4.8, 1.2 + 1.1 * len(groups) * max(1, len(series)) ** 0.5), 3.0)
    ax = fig.add_subplot(1, 1, 1)
    k = max(1, len(series))
    width = 0.8 / k
    for j, (label, values) in enumerate(series):
        xs = [i - 0.4 + width * (j + 0.5) for i in range(len(groups))]
        vals = [0.0 if v is None else float(v) for v in values]
        bars = ax.bar(xs, vals, width * 0.95, label=label, color=RUN_COLORS[j % len(RUN_COLORS)])
        for b, v in zip(bars, values):
            ax.text(b.get_x() + b.get_width() / 2, b.get_height(), "n/a" if v is None else f"{v:.0f}",
                    ha="center", va="bottom", fontsize=7)
    ax.set_xticks(range(len(groups)))
    ax.set_xticklabels(groups, fontsize=8)
    ax.set_ylabel(ylabel, fontsize=8)
    if ymax is not None:
        ax.set_ylim(0, ymax * 1.12)
    ax.set_title(title, fontsize=9)
    ax.tick_params(labelsize=7)
    ax.grid(True, axis="y", lw=0.3, alpha=0.6)
    if len(series) > 1:
        ax.legend(fontsize=7, frameon=False, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return _png(fig)


def outcome_bars(runs: list[tuple[str, dict]]) -> bytes:
    """Stacked horizontal bars: how the episodes of each run ended."""
    fig = _figure(6.4, 0.9 + 0.45 * len(runs))
    ax = fig.add_subplot(1, 1, 1)
    labels = [name for name, _ in runs]
    for i, (_, counts) in enumerate(runs):
        left = 0
        for outcome, color in OUTCOME_COLORS.items():
            v = counts.get(outcome, 0)
            if v:
                ax.barh(i, v, left=left, color=color, edgecolor="white", lw=0.5,
                        label=outcome if outcome not in ax.get_legend_handles_labels()[1] else None)
                ax.text(left + v / 2, i, str(v), ha="center", va="center", fontsize=7,
                        color="white" if outcome in ("collision", "policy_error", "sim_error", "success") else "black")
                left += v
    ax.set_yticks(range(len(labels)))
    ax.set_yticklabels(labels, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("episodes", fontsize=8)
    ax.set_title("Episode outcomes", fontsize=9)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=7, frameon=False, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return _png(fig)
