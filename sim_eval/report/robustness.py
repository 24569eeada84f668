"""The robustness report of `sim-eval stress`: the table as a heat map
(resilience per condition and metric, values printed), the table itself, and
a gallery of one frame under each condition. One self-contained HTML file."""
from __future__ import annotations

import base64
import html
from pathlib import Path

import cv2
import numpy as np

from sim_eval.report.charts import _figure, _png
from sim_eval.stress.apply import Stressor
from sim_eval.stress.conditions import FRAME, Stress

REPORT_FILE = "report.html"
HEATMAP_FILE = "robustness_heatmap.png"


def heatmap_png(table: dict) -> bytes:
    """Rows: conditions; columns: metrics; colour: resilience (stressed / clean,
    clean row 1); text: the metric's value."""
    names = table["metrics"]
    rows = table["conditions"]
    res = np.array([[np.nan if r["resilience"].get(k) is None else r["resilience"][k] for k in names]
                    for r in rows], dtype=float)
    fig = _figure(1.8 + 1.1 * len(names), 0.9 + 0.28 * len(rows))
    ax = fig.add_subplot(1, 1, 1)
    im = ax.imshow(np.clip(res, 0, 1.2), cmap="RdYlGn", vmin=0.0, vmax=1.2, aspect="auto")
    ax.set_xticks(range(len(names)), names, fontsize=8)
    ax.set_yticks(range(len(rows)), [r["condition"] for r in rows], fontsize=7)
    for i, r in enumerate(rows):
        for j, k in enumerate(names):
            v = r["metrics"].get(k)
            ax.text(j, i, "-" if v is None else f"{v:.0f}", ha="center", va="center", fontsize=6.5)
    ax.set_title(f"{table.get('policy')}: value (text), resilience vs clean (colour)", fontsize=9)
    fig.colorbar(im, ax=ax, fraction=0.04, pad=0.02, label="resilience")
    return _png(fig)


def gallery(frame0: np.ndarray, depth0, road0, instruction: str, key: str, conditions: list[Stress],
            other: np.ndarray | None = None, width: int = 320, remount=None) -> list:
    """(label, PNG bytes, caption) of the frame under each condition. Whole-frame
    conditions are run over a short moving sequence and shown at the first
    step they change the frame; camera_mount shows the frame re-rendered with
    the drawn camera (`remount(stress)` -> rgb, depth, road)."""
    h, w = frame0.shape[:2]
    out = []
    for st in conditions:
        frame, depth, road = remount(st) if remount is not None and st.has("camera_mount") else (frame0, depth0, road0)
        stressor = Stressor(st, key, 64.0)
        shown = (lambda: other) if other is not None else (lambda: np.full_like(frame, 96))
        img = stressor.frame(frame, 0, other=shown, depth=depth, road=road)
        note = ""
        if any(st.has(n) for n in FRAME):
            for k in range(1, 60):
                moved = np.roll(frame, 6 * k, axis=1)
                img = stressor.frame(moved, k, other=shown, depth=None if depth is None else np.roll(depth, 6 * k, axis=1),
                                     road=None if road is None else np.roll(road, 6 * k, axis=1))
                if not np.array_equal(img, moved):
                    note = f" (step {k}: not the frame of that step)"
                    break
        small = cv2.resize(img, (width, max(1, int(round(h * width / w)))), interpolation=cv2.INTER_AREA)
        ok, buf = cv2.imencode(".png", cv2.cvtColor(small, cv2.COLOR_RGB2BGR))
        out.append((st.label, buf.tobytes(), stressor.instruction(instruction) + note))
    return out


def _uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode()


def _fmt(v, pct=True) -> str:
    return "-" if v is None else (f"{v:.1f}" if pct else f"{v:.2f}")


def table_html(table: dict) -> str:
    names = table["metrics"]
    head = "".join(f"<th>{html.escape(n)}</th>" for n in names) + "".join(
        f"<th>{html.escape(n)} RR</th>" for n in names if n != "collisions")
    body = []
    for r in table["conditions"] + [{"condition": "mean (stressed)", "metrics": table["mean"],
                                     "resilience": table["mean_resilience"]}]:
        cells = "".join(f"<td>{_fmt(r['metrics'].get(n))}</td>" for n in names) + "".join(
            f"<td>{_fmt(r['resilience'].get(n), False)}</td>" for n in names if n != "collisions")
        body.append(f"<tr><th>{html.escape(r['condition'])}</th>{cells}</tr>")
    return f"<table><tr><th>condition</th>{head}</tr>{''.join(body)}</table>"


def write_report(out_dir, table: dict, frame_info, conditions: list[Stress]) -> Path:
    """report.html (and the heat map PNG beside it) in `out_dir`."""
    out = Path(out_dir)
    png = heatmap_png(table)
    (out / HEATMAP_FILE).write_bytes(png)
    frame, depth, road, instruction, key, other, *extra = frame_info     # extra: the camera_mount re-render
    figs = "".join(f"<figure><img src='{_uri(p)}' alt='{html.escape(label)}'><figcaption><b>{html.escape(label)}"
                   f"</b><br>{html.escape(cap)}</figcaption></figure>"
                   for label, p, cap in gallery(frame, depth, road, instruction, key, conditions, other,
                                                remount=extra[0] if extra else None))
    doc = f"""<!doctype html><html><head><meta charset="utf-8"><title>Robustness: {html.escape(str(table.get('policy')))}</title>
<style>body{{font-family:sans-serif;margin:1.5em}} table{{border-collapse:collapse;font-size:12px}}
td,th{{border:1px solid #ccc;padding:2px 6px;text-align:right}} figure{{display:inline-block;margin:4px;width:330px;
vertical-align:top;font-size:11px}} img{{max-width:100%}}</style></head><body>
<h1>Robustness of {html.escape(str(table.get('policy')))} ({html.escape(table['kind'])})</h1>
<p>Source: {html.escape(str(table.get('source')))}. mRR ({html.escape(table['primary'])}):
<b>{_fmt(table.get('mRR'), False)}</b> (mean over the stressed conditions of stressed / clean).</p>
<h2>Heat map</h2><img id="heatmap" src="{_uri(png)}" alt="robustness heat map">
<h2>Table</h2>{table_html(table)}
<h2>Gallery: one frame under each condition</h2>{figs}
</body></html>"""
    path = out / REPORT_FILE
    path.write_text(doc)
    return path
