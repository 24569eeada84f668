"""`report.html`: one self-contained page per run (or comparing several runs).

Everything is inlined (base64 JPEG frames, PNG charts and plots, CSS, a few
lines of JS), so the file can be mailed or attached as a CI artifact. Videos,
if a run has them, are linked as files next to the page.

Sections (element ids, tested): `summary-closed-loop`, `summary-open-loop`,
`charts`, `gallery`, `failures`, `trajectories`, `videos`, `skipped`.
"""
from __future__ import annotations

import html
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from envs.errors import InputError
from envs.families import get_family
from sim_eval import correlate
from sim_eval.failures import failed_calls_text
from sim_eval.report import charts
from sim_eval.report.gallery import (Picture, SampleSource, closed_loop_pictures, failure_frame, gallery_frame,
                                     open_loop_picture, png_uri)
from sim_eval.report.runs import CLOSED, OPEN, RunData, load_run
from sim_eval.report.topdown import RUN_COLORS, trajectory_png
from sim_eval.report.timeline import timeline_png

CLOSED_FAILURES = ("wrong_stop", "missed", "false_stop", "collision", "offroad", "timeout", "policy_error",
                   "sim_error")
OPEN_FAILURES = ("FP", "FN", "low IoU", "policy_error")
OPEN_FAILURE_TEXT = {"FP": "FP: said a target exists where there is none", "FN": "FN: missed an existing target",
                     "low IoU": "TP with IoU < 0.3: right answer, wrong place", "policy_error": "policy error"}
CLOSED_FAILURE_TEXT = {"wrong_stop": "wrong_stop: stopped outside every true region",
                       "missed": "missed: declined though a target exists",
                       "false_stop": "false_stop: stopped on a no-target episode",
                       "collision": "collision", "offroad": "offroad", "timeout": "timeout: never stopped or declined",
                       "policy_error": "policy_error: the policy raised or hung",
                       "sim_error": "sim_error: the simulation failed"}
LOW_IOU = 0.3

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:0 auto;max-width:1500px;padding:0 18px 40px;
color:#222;background:#fafafa}
h1{font-size:1.5em;margin:18px 0 4px}h2{font-size:1.2em;margin-top:30px;border-bottom:2px solid #ddd;padding-bottom:3px}
h3{font-size:1.0em;margin:16px 0 6px}
table{border-collapse:collapse;font-size:13px;margin:6px 0 12px;background:#fff}
th,td{border:1px solid #ddd;padding:3px 8px;text-align:right}th{background:#f0f0f0}
td:first-child,th:first-child{text-align:left}
.grid{display:flex;flex-wrap:wrap;gap:10px}
figure{margin:0;background:#fff;border:1px solid #ddd;padding:5px;width:482px}
figure img{display:block;width:100%;height:auto}
figcaption{font-size:12px;line-height:1.35;margin-top:4px}
figcaption .instr{font-style:italic;display:block}
.episode{background:#fff;border:1px solid #e3e3e3;padding:8px;margin-bottom:10px}
.episode .grid{display:grid;grid-template-columns:repeat(var(--k,1),minmax(0,482px));gap:10px}
.episode .grid figure{border:none;padding:0;width:auto}
.tag{display:inline-block;padding:0 5px;border-radius:3px;background:#eee;font-size:11px;margin-right:4px}
.ok{background:#c9efc9}.bad{background:#f6c9c5}.muted{color:#777}
.sw{display:inline-block;width:12px;height:12px;vertical-align:middle;border:1px solid #888;margin:0 3px 0 8px}
figure.traj{width:auto;max-width:820px}figure.traj img{max-width:100%}
pre{background:#fff;border:1px solid #ddd;padding:6px;font-size:12px;overflow-x:auto}
"""

IMAGE_CHECK_JS = """
<script>
function simEvalCheckImages(){var imgs=document.images,ok=0;
for(var i=0;i<imgs.length;i++){if(imgs[i].complete&&imgs[i].naturalWidth>0){ok++;}}
document.documentElement.setAttribute('data-images-decoded',ok+'/'+imgs.length);}
window.addEventListener('load',simEvalCheckImages);
</script>
"""

GOOD = {"success", "declined", "TP", "TN"}


@dataclass
class ReportResult:
    path: Path
    runs: list[RunData]
    images: int = 0
    seconds: float = 0.0
    problems: list[str] = field(default_factory=list)   # pictures that could not be made


def _e(x) -> str:
    return html.escape("" if x is None else str(x))


def _f(v, d: int = 1) -> str:
    return "-" if v is None else f"{v:.{d}f}"


def _c(g: dict, key: str, d: int = 1) -> str:
    """A figure with its 95% interval (the summary's `KEY_ci`), e.g. `78.6 [70.1, 85.2]`."""
    v, ci = g.get(key), g.get(f"{key}_ci")
    if v is None or not ci:
        return _f(v, d)
    return f'{v:.{d}f} <small class="ci" title="95% interval">[{ci[0]:.{d}f}, {ci[1]:.{d}f}]</small>'


def _table(head: list[str], rows: list[list]) -> str:
    h = "".join(f"<th>{_e(c)}</th>" for c in head)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{h}</tr>{body}</table>"


def _tag(text, good: bool | None = None) -> str:
    cls = "tag" + ("" if good is None else (" ok" if good else " bad"))
    return f'<span class="{cls}">{_e(text)}</span>'


# --------------------------------------------------------------- tables

CL_HEAD = ["run", "n", "goal reach %", "decline %", "collision %", "false stop %", "final dist m",
           "time to goal s", "frame msIoU", "frame acc %", "episodes/min", "failed policy calls"]


def _failed_calls(s: dict) -> str:
    """Failed policy calls beside the scores (sim_eval.failures): "k/n (class m, ...)"."""
    return _e(failed_calls_text(s, by_class=True))


def _cl_cells(name: str, g: dict, s: dict | None = None) -> list:
    cells = [_e(name), g.get("n", 0), _c(g, "goal_reach_rate"), _c(g, "decline_rate"),
             _c(g, "collision_rate"), _c(g, "false_stop_rate"), _c(g, "mean_final_distance_m", 2),
             _c(g, "mean_time_to_goal_s", 1)]
    if s is not None:
        cells += [_c(s, "frame_msIoU"), _c(s, "frame_accuracy"), _f(s.get("episodes_per_min")),
                  _failed_calls(s)]
    else:
        cells += ["", "", "", ""]
    return cells


def closed_loop_tables(runs: list[RunData]) -> str:
    out = [_table(CL_HEAD, [_cl_cells(r.label + (" [reads GT]" if r.summary.get("reads_ground_truth") else ""),
                                      r.summary, r.summary) for r in runs])]
    out += [f"<p>{_e(r.label)}: {r.summary['n_unsolvable']} target episode(s) not solvable (no target region "
            f"present in time along the approach); goal reach over the solvable ones "
            f"{_c(r.summary, 'goal_reach_rate_solvable')} %</p>" for r in runs if r.summary.get("n_unsolvable")]
    rows = []
    for t in ("no-target", "single-target", "multi-target"):
        for r in runs:
            g = (r.summary.get("by_type") or {}).get(t)
            if g and g.get("n"):
                rows.append(_cl_cells(f"{t} | {r.label}", g))
    for r in runs:
        for fam, g in (r.summary.get("by_family") or {}).items():
            rows.append(_cl_cells(f"family {fam} | {r.label}", g))
    if rows:
        out.append("<h3>By type and family</h3>" + _table(CL_HEAD[:8], [c[:8] for c in rows]))
    orow = []
    for r in runs:
        oc = r.summary.get("outcomes") or {}
        orow.append([_e(r.label)] + [oc.get(o, 0) for o in oc] +
                    [", ".join(f"{k} {v}" for k, v in (r.summary.get("status_counts") or {}).items())])
    if runs and runs[0].summary.get("outcomes"):
        out.append("<h3>Outcomes</h3>" + _table(["run"] + list(runs[0].summary["outcomes"]) + ["status"], orow))
    return "\n".join(out)


OL_HEAD = ["run", "n", "msIoU", "P@0.1", "P@0.2", "Acc", "gIoU", "cIoU", "N-acc", "T-acc", "ms/sample",
           "failed policy calls"]


def _ol_cells(name: str, s: dict) -> list:
    return [_e(name), s.get("n", 0), _c(s, "msIoU", 2), _c(s, "P@0.1", 2), _c(s, "P@0.2", 2),
            _c(s, "accuracy", 2), _c(s, "gIoU", 2), _c(s, "cIoU", 2), _c(s, "N-acc", 2),
            _c(s, "T-acc", 2), _f(s.get("ms_per_sample"), 2), _failed_calls(s)]


def _ol_family(run: RunData) -> dict[str, dict]:
    from sim_eval.open_loop import summarize_rows
    fams = sorted({str(r.get("family")) for r in run.rows})
    return {f: summarize_rows([r for r in run.rows if str(r.get("family")) == f]) for f in fams}


def open_loop_tables(runs: list[RunData]) -> str:
    out = [_table(OL_HEAD, [_ol_cells(r.label + (" [reads GT]" if r.summary.get("reads_ground_truth") else ""),
                                      r.summary) for r in runs])]
    rows = []
    for t in ("no-target", "single-target", "multi-target"):
        for r in runs:
            g = (r.summary.get("by_type") or {}).get(t) or {}
            if g.get("n"):
                rows.append([_e(f"{t} | {r.label}"), g.get("n"), _c(g, "msIoU", 2), _c(g, "P@0.1", 2),
                             _c(g, "P@0.2", 2), _c(g, "accuracy", 2)])
    for r in runs:
        for fam, g in _ol_family(r).items():
            rows.append([_e(f"family {fam} | {r.label}"), g.get("n"), _c(g, "msIoU", 2), _c(g, "P@0.1", 2),
                         _c(g, "P@0.2", 2), _c(g, "accuracy", 2)])
    if rows:
        out.append("<h3>By type and family</h3>" + _table(["group", "n", "msIoU", "P@0.1", "P@0.2", "Acc"], rows))
    conf = [[_e(r.label)] + [(r.summary.get("confusion") or {}).get(c, 0) for c in ("TP", "TN", "FP", "FN")] +
            [r.summary.get("invalid_predictions", 0)] for r in runs]
    out.append("<h3>Existence confusion</h3>" + _table(["run", "TP", "TN", "FP", "FN", "invalid"], conf))
    return "\n".join(out)


# --------------------------------------------------------------- charts

def _img(uri: str, alt: str, cls: str = "") -> str:
    return f'<img src="{uri}" alt="{_e(alt)}"{f" class={cls!r}" if cls else ""}>'


def closed_loop_charts(runs: list[RunData]) -> list[tuple[str, bytes]]:
    types = ("no-target", "single-target", "multi-target")
    groups = ["no-target\n(decline %)", "single-target\n(goal reach %)", "multi-target\n(goal reach %)"]
    series = []
    for r in runs:
        bt = r.summary.get("by_type") or {}
        series.append((r.label, [(bt.get(t) or {}).get("decline_rate" if t == "no-target" else "goal_reach_rate")
                                 for t in types]))
    out = [("Closed loop by type", charts.grouped_bars(groups, series, "Closed loop by type"))]
    fams = sorted({f for r in runs for f in (r.summary.get("by_family") or {})})
    if fams:
        groups, series = [], []
        for metric, label in (("goal_reach_rate", "goal reach %"), ("decline_rate", "decline %"),
                              ("collision_rate", "collision %")):
            groups += [f"{fam}\n{label}" for fam in fams]
        for r in runs:
            bf = r.summary.get("by_family") or {}
            vals = []
            for metric in ("goal_reach_rate", "decline_rate", "collision_rate"):
                vals += [(bf.get(fam) or {}).get(metric) for fam in fams]
            series.append((r.label, vals))
        out.append(("Closed loop by family", charts.grouped_bars(groups, series, "Closed loop by family")))
    out.append(("Episode outcomes", charts.outcome_bars(
        [(r.label, {**(r.summary.get("outcomes") or {}),
                    **{k: v for k, v in (r.summary.get("status_counts") or {}).items() if k != "ok"}})
         for r in runs])))
    return out


def open_loop_charts(runs: list[RunData]) -> list[tuple[str, bytes]]:
    types = ("no-target", "single-target", "multi-target")
    series = [(r.label, [((r.summary.get("by_type") or {}).get(t) or {}).get("msIoU") for t in types]) for r in runs]
    out = [("msIoU by type", charts.grouped_bars(list(types), series, "Open loop: msIoU by type"))]
    fam_of = [_ol_family(r) for r in runs]
    fams = sorted({f for d in fam_of for f in d})
    groups = [f"{f}\n{m}" for m in ("msIoU", "Acc") for f in fams]
    series = [(r.label, [(d.get(f) or {}).get(k) for k in ("msIoU", "accuracy") for f in fams])
              for r, d in zip(runs, fam_of)]
    out.append(("by family", charts.grouped_bars(groups, series, "Open loop by family")))
    series = [(r.label, [r.summary.get(k) for k in ("msIoU", "P@0.1", "P@0.2", "accuracy", "N-acc", "T-acc")])
              for r in runs]
    out.append(("overall", charts.grouped_bars(["msIoU", "P@0.1", "P@0.2", "Acc", "N-acc", "T-acc"], series,
                                               "Open loop: overall")))
    return out


# --------------------------------------------------------------- pictures

class _Pictures:
    """Makes (and caches) the frame pictures a report needs, one replay per episode."""

    def __init__(self, width: int, quiet: bool, log):
        self.width, self.quiet, self.log = width, quiet, log
        self.cache: dict[tuple, Picture] = {}
        self.problems: list[str] = []
        self.sources: dict[str, SampleSource | str] = {}

    def closed(self, jobs: list[tuple[RunData, dict, list[dict]]]) -> None:
        for run, row, recs in tqdm(jobs, disable=self.quiet or not jobs, desc="report: frames", unit="ep",
                                   dynamic_ncols=True, file=sys.stderr):
            recs = [r for r in recs if r is not None]
            if not recs:
                continue
            spec = run.scenarios.get(row["id"])
            key = lambda rec: (str(run.path), row["id"], int(rec["step"]))  # noqa: E731
            if spec is None:
                self.problems.append(f"{run.label} {row['id']}: frames cannot be re-rendered "
                                     "(episode not in the run's scenarios.yaml)")
                for rec in recs:
                    self.cache[key(rec)] = Picture("", "", "no scenario to re-render")
                continue
            try:
                pics = closed_loop_pictures(spec, row, recs, self.width)
            except Exception as exc:  # noqa: BLE001 - a picture must never stop the report
                self.problems.append(f"{run.label} {row['id']}: re-rendering failed ({type(exc).__name__}: {exc})")
                pics = {}
            for rec in recs:
                self.cache[key(rec)] = pics.get(int(rec["step"]), Picture("", "", "could not re-render"))

    def closed_get(self, run: RunData, row: dict, rec: dict | None) -> Picture | None:
        if rec is None:
            return None
        return self.cache.get((str(run.path), row["id"], int(rec["step"])))

    def open(self, run: RunData, row: dict) -> Picture | None:
        key = (str(run.path), row["id"])
        if key in self.cache:
            return self.cache[key]
        src = self.sources.get(str(run.path))
        if src is None:
            try:
                src = SampleSource(run.info.get("source") or {})
            except ValueError as exc:
                src = str(exc)
                self.problems.append(f"{run.label}: sample images cannot be regenerated ({exc})")
            self.sources[str(run.path)] = src
        if isinstance(src, str):
            pic = Picture("", "", src)
        else:
            try:
                pic = open_loop_picture(src, row, self.width)
            except Exception as exc:  # noqa: BLE001
                self.problems.append(f"{run.label} {row['id']}: sample image failed ({type(exc).__name__}: {exc})")
                pic = Picture("", "", "could not regenerate")
        self.cache[key] = pic
        return pic


def _figure_html(pic: Picture | None, lines: list[str], alt: str) -> str:
    if pic is not None and pic.uri:
        body = _img(pic.uri, alt)
    else:
        why = pic.error if pic is not None else "no grounding frame (the episode ended before any)"
        body = f'<div class="muted" style="padding:20px 6px">no picture: {_e(why)}</div>'
    cap = "<br>".join(lines + ([_e(pic.caption)] if pic is not None and pic.caption else []))
    return f"<figure>{body}<figcaption>{cap}</figcaption></figure>"


def _episode_ids(runs: list[RunData]) -> list[str]:
    seen, out = set(), []
    for r in runs:
        for row in r.rows:
            if row["id"] not in seen:
                seen.add(row["id"])
                out.append(row["id"])
    return out


def _cl_failed(row: dict) -> str | None:
    if row.get("status", "ok") != "ok":
        return row.get("status")
    return row.get("outcome") if row.get("outcome") in CLOSED_FAILURES else None


def _ol_failed(row: dict) -> str | None:
    if row.get("status", "ok") != "ok":
        return "policy_error"
    if row.get("outcome") in ("FP", "FN"):
        return row["outcome"]
    if row.get("outcome") == "TP" and float(row.get("iou") or 0.0) < LOW_IOU:
        return "low IoU"
    return None


def _instr(row: dict) -> str:
    return f'<span class="instr">&ldquo;{_e(row.get("instruction"))}&rdquo;</span>'


def _spread(rows: list[dict], n: int) -> list[dict]:
    """Up to n rows, round-robin over types so every type shows."""
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(str(r.get("type")), []).append(r)
    out, i = [], 0
    while len(out) < n and any(i < len(v) for v in by.values()):
        for v in by.values():
            if i < len(v) and len(out) < n:
                out.append(v[i])
        i += 1
    return out


# --------------------------------------------------------------- sections

def _failures_by_outcome(runs: list[RunData], failed) -> dict[str, list[tuple[RunData, dict]]]:
    """Each run's failed rows (`failed(row)`: the failure class or None), grouped by class."""
    out: dict[str, list[tuple[RunData, dict]]] = {}
    for r in runs:
        for row in r.rows:
            why = failed(row)
            if why:
                out.setdefault(why, []).append((r, row))
    return out


def _render_closed_pictures(runs: list[RunData], pics: _Pictures, gallery_ids: list, failures: dict,
                            failures_max: int) -> None:
    """Render every frame the gallery and the failures show, in one batch per episode."""
    jobs: dict[tuple, tuple[RunData, dict, list]] = {}
    for r in runs:
        for row in r.rows:
            if row["id"] in gallery_ids:
                jobs.setdefault((str(r.path), row["id"]), (r, row, []))[2].append(gallery_frame(row))
    for why, items in failures.items():
        for r, row in items[:failures_max]:
            jobs.setdefault((str(r.path), row["id"]), (r, row, []))[2].append(failure_frame(row))
    pics.closed(list(jobs.values()))


def _closed_gallery(runs: list[RunData], pics: _Pictures, gallery_ids: list, n_ids: int) -> str:
    """One frame per episode: side by side for several runs."""
    g = [f"<p>One frame per episode (the middle of those with a target in view): prediction "
         f"<span class='sw' style='background:rgb(40,210,60)'></span>green, ground truth "
         f"<span class='sw' style='background:rgb(230,40,40)'></span>red, overlap "
         f"<span class='sw' style='background:rgb(250,220,40)'></span>yellow. "
         f"Showing {len(gallery_ids)} of {n_ids} episodes.</p>"]
    single, flat = len(runs) == 1, []
    for sid in gallery_ids:
        first = next(r.row(sid) for r in runs if r.row(sid) is not None)
        figs = []
        for r in runs:
            row = r.row(sid)
            if row is None:
                continue
            oc = row.get("outcome") or row.get("status")
            head = (f'<b>{_e(sid)}</b> {_tag(row.get("family"))}{_tag(row.get("type"))}{_tag(oc, oc in GOOD)} '
                    f'<a href="#traj-{_e(sid)}">trajectory</a>' if single else f"{_tag(r.label)} {_tag(oc, oc in GOOD)}")
            figs.append(_figure_html(pics.closed_get(r, row, gallery_frame(row)), [head, _instr(row)],
                                     f"{sid} {r.label}"))
        if single:
            flat += figs
            continue
        g.append(f'<div class="episode"><b>{_e(sid)}</b> {_tag(first.get("family"))}{_tag(first.get("type"))}'
                 f' <a href="#traj-{_e(sid)}">trajectory</a><div class="grid" style="--k:{len(figs)}">'
                 f'{"".join(figs)}</div></div>')
    if single:
        g.append(f"<div class='grid'>{''.join(flat)}</div>")
    return "\n".join(g)


def _closed_failure_figure(r: RunData, row: dict, why: str, pics: _Pictures) -> str:
    extra = [f"{_tag(r.label)} <b>{_e(row['id'])}</b> {_tag(row.get('type'))}", _instr(row)]
    if row.get("final_distance_m") is not None:
        extra.append(f"final distance to the nearest true region {row['final_distance_m']:.1f} m")
    if row.get("error"):
        extra.append(f"<span class='muted'>{_e(str(row['error'])[:300])}</span>")
    extra.append(f'<a href="#traj-{_e(row["id"])}">trajectory</a>')
    pic = pics.closed_get(r, row, failure_frame(row))
    if pic is not None and pic.caption:
        extra.insert(2, _e(pic.caption))
        pic = Picture(pic.uri, "", pic.error)
    return _figure_html(pic, extra, f"{row['id']} {why}")


def _closed_failures(failures: dict, pics: _Pictures, failures_max: int) -> str:
    """The failed episodes by outcome, up to `failures_max` pictures each."""
    f = ["<p class='muted'>For a miss, a frame with the target in view; for a wrong or false stop, the last frame "
         "that said a target is there; otherwise the last frame the policy saw.</p>"]
    if not failures:
        f.append("<p>No failed episodes.</p>")
    for why in CLOSED_FAILURES:
        items = failures.get(why) or []
        if not items:
            continue
        figs = [_closed_failure_figure(r, row, why, pics) for r, row in items[:failures_max]]
        more = f" (showing {failures_max})" if len(items) > failures_max else ""
        f.append(f"<h3>{_e(CLOSED_FAILURE_TEXT.get(why, why))}: {len(items)}{more}</h3>"
                 f"<div class='grid'>{''.join(figs)}</div>")
    return "\n".join(f)


def _episode_scene(runs: list[RunData], sid: str, pics: _Pictures):
    """The scene of episode `sid` from the first run that kept its scenario (None if none did or it fails)."""
    for r in runs:
        if r.row(sid) is not None and sid in r.scenarios:
            try:
                spec = r.scenarios[sid]
                return get_family(spec.family).build_scene(spec)
            except Exception as exc:  # noqa: BLE001
                pics.problems.append(f"{sid}: scene could not be built ({type(exc).__name__}: {exc})")
    return None


def _trajectory_figures(runs: list[RunData], pics: _Pictures, sid: str) -> tuple[str, str]:
    """(trajectory figure, timeline figure) of one episode over every run that has it."""
    entries, first = [], None
    for j, r in enumerate(runs):
        row = r.row(sid)
        if row is not None:
            first = first or row
            entries.append((r.label, row, RUN_COLORS[j % len(RUN_COLORS)]))
    scene = _episode_scene(runs, sid, pics)
    try:
        png = trajectory_png(entries, scene, title=f"{sid}: {first.get('instruction')}")
        body = _img(png_uri(png), f"trajectory {sid}")
    except Exception as exc:  # noqa: BLE001
        pics.problems.append(f"{sid}: trajectory plot failed ({type(exc).__name__}: {exc})")
        body = f"<div class='muted'>no plot: {_e(exc)}</div>"
    timeline = (f'<figure class="traj"><div>{_timelines(entries, pics)}</div><figcaption><b>{_e(sid)}</b> '
                f'<a href="#traj-{_e(sid)}">trajectory</a></figcaption></figure>')
    trajectory = (f'<figure class="traj" id="traj-{_e(sid)}">{body}<figcaption><b>{_e(sid)}</b> '
                  f'{_tag(first.get("family"))}{_tag(first.get("type"))} {_instr(first)}</figcaption></figure>')
    return trajectory, timeline


def _closed_trajectories(runs: list[RunData], pics: _Pictures, ids: list, traj_max: int) -> tuple[str, str]:
    """The trajectories and timelines sections of the first `traj_max` episodes."""
    t = [f"<p>Top-down, metres: road light grey, landmarks dark grey, true target regions red; each run's path "
         f"(dot start, square end, X crash), goal estimates (dots) and final goal (star). "
         f"Showing {min(traj_max, len(ids))} of {len(ids)} episodes.</p>"]
    tfigs: list[str] = []
    tl = ["<p>Per episode and run: existence probability and IoU per grounding (shaded: the target in "
          "view), the controller's goal error in metres (right axis) and its commit (dashed).</p>"]
    for sid in tqdm(ids[:traj_max], disable=pics.quiet or not ids, desc="report: trajectories", unit="ep",
                    dynamic_ncols=True, file=sys.stderr):
        trajectory, timeline = _trajectory_figures(runs, pics, sid)
        tl.append(timeline)
        tfigs.append(trajectory)
    t.append(f"<div class='grid'>{''.join(tfigs)}</div>")
    return "\n".join(t), "\n".join(tl)


def _closed_sections(runs: list[RunData], pics: _Pictures, gallery_max: int, failures_max: int,
                     traj_max: int) -> tuple[str, str, str, str]:
    """The closed-loop gallery, failures, trajectories and timelines sections."""
    ids = _episode_ids(runs)
    gallery_ids = ids[:gallery_max]
    failures = _failures_by_outcome(runs, _cl_failed)
    _render_closed_pictures(runs, pics, gallery_ids, failures, failures_max)
    gallery = _closed_gallery(runs, pics, gallery_ids, len(ids))
    failed = _closed_failures(failures, pics, failures_max)
    return (gallery, failed, *_closed_trajectories(runs, pics, ids, traj_max))


def _timelines(entries: list, pics: _Pictures) -> str:
    """Each run's timeline of the episode (existence, IoU, goal error, commit)."""
    out = []
    for label, row, _ in entries:
        try:
            png = timeline_png(row, f"{label}: {row.get('outcome') or row.get('status')}")
            out.append(_img(png_uri(png), f"timeline {row.get('id')} {label}"))
        except Exception as exc:  # noqa: BLE001
            pics.problems.append(f"{row.get('id')}: timeline failed ({type(exc).__name__}: {exc})")
    return "".join(out)


def _open_gallery(runs: list[RunData], pics: _Pictures, gallery_max: int) -> str:
    """Up to `gallery_max` samples spread over the types: side by side for several runs."""
    pick = [r["id"] for r in _spread(runs[0].rows, gallery_max)]
    g = ["<p>Prediction green, ground truth red, overlap yellow. "
         f"Showing {len(pick)} of {len(_episode_ids(runs))} samples.</p>"]
    single, flat = len(runs) == 1, []
    for sid in tqdm(pick, disable=pics.quiet or not pick, desc="report: samples", unit="sample",
                    dynamic_ncols=True, file=sys.stderr):
        figs = []
        row0 = None
        for r in runs:
            row = r.row(sid)
            if row is None:
                continue
            row0 = row0 or row
            oc = row.get("outcome")
            head = (f'<b>{_e(sid)}</b> {_tag(row.get("family"))}{_tag(row.get("type"))}{_tag(oc, oc in GOOD)}'
                    if single else f"{_tag(r.label)} {_tag(oc, oc in GOOD)}")
            figs.append(_figure_html(pics.open(r, row), [head, _instr(row)], f"{sid} {r.label}"))
        if single:
            flat += figs
            continue
        g.append(f'<div class="episode"><b>{_e(sid)}</b> {_tag(row0.get("family"))}{_tag(row0.get("type"))}'
                 f'<div class="grid" style="--k:{len(figs)}">{"".join(figs)}</div></div>')
    if single:
        g.append(f"<div class='grid'>{''.join(flat)}</div>")
    return "\n".join(g)


def _open_failures(runs: list[RunData], pics: _Pictures, failures_max: int) -> str:
    """The failed samples by class, up to `failures_max` pictures each."""
    f = []
    groups = _failures_by_outcome(runs, _ol_failed)
    if not groups:
        f.append("<p>No failed samples.</p>")
    for why in OPEN_FAILURES:
        items = groups.get(why) or []
        if not items:
            continue
        figs = []
        for r, row in items[:failures_max]:
            extra = [f"{_tag(r.label)} <b>{_e(row['id'])}</b>", _instr(row)]
            if row.get("error"):
                extra.append(f"<span class='muted'>{_e(str(row['error'])[:300])}</span>")
            figs.append(_figure_html(pics.open(r, row), extra, f"{row['id']} {why}"))
        more = f" (showing {failures_max})" if len(items) > failures_max else ""
        f.append(f"<h3>{_e(OPEN_FAILURE_TEXT[why])}: {len(items)}{more}</h3><div class='grid'>{''.join(figs)}</div>")
    return "\n".join(f)


def _open_sections(runs: list[RunData], pics: _Pictures, gallery_max: int, failures_max: int) -> tuple[str, str]:
    """The open-loop gallery and failures sections."""
    return _open_gallery(runs, pics, gallery_max), _open_failures(runs, pics, failures_max)


def _videos_section(runs: list[RunData], out_path: Path) -> str:
    items = []
    for r in runs:
        vids = sorted((r.path / "videos").glob("*.mp4")) if (r.path / "videos").is_dir() else []
        for v in vids:
            rel = os.path.relpath(v, out_path.parent)
            items.append(f'<figure><video controls preload="none" width="480" src="{_e(rel)}"></video>'
                         f'<figcaption>{_tag(r.label)} <a href="{_e(rel)}">{_e(v.name)}</a></figcaption></figure>')
    if not items:
        return "<p class='muted'>No videos (make them with <code>--video</code>).</p>"
    return f"<div class='grid'>{''.join(items)}</div>"


def _skipped_section(runs: list[RunData], problems: list[str]) -> str:
    parts = []
    for r in runs:
        lines = [f"skipped {s}" for s in r.skipped] + list(r.notes)
        if lines:
            parts.append(f"<h3>{_e(r.label)}: {len(r.skipped)} row(s) skipped</h3><pre>{_e(chr(10).join(lines))}</pre>")
    if problems:
        parts.append(f"<h3>Pictures not made: {len(problems)}</h3><pre>{_e(chr(10).join(problems))}</pre>")
    return "".join(parts) or "<p>No rows skipped; every picture was made.</p>"


# --------------------------------------------------------------- entry point

def _default_out(run_dirs: list[Path]) -> Path:
    if len(run_dirs) == 1:
        return run_dirs[0] / "report.html"
    parent = Path(os.path.commonpath([str(p.resolve()) for p in run_dirs]))
    if parent in [p.resolve() for p in run_dirs]:
        parent = parent.parent
    return parent / "comparison-report.html"


def _unique_names(runs: list[RunData]) -> None:
    seen: dict[str, int] = {}
    for r in runs:
        if r.name in seen:
            seen[r.name] += 1
            r.name = f"{r.name}#{seen[r.name]}"
        else:
            seen[r.name] = 1


def _correlation_section(dirs: list[Path]) -> str:
    """With open- and closed-loop runs of enough policies: how well each open-loop
    metric predicts each closed-loop one (sim_eval.correlate), table and scatter."""
    try:
        points = correlate.pair_runs([correlate.load_run(d) for d in dirs])
    except InputError as exc:
        return f"<p class='muted'>No correlation: {_e(exc)}</p>"
    if len(points) < correlate.MIN_POLICIES:
        return (f"<p class='muted'>Needs an open-loop (<code>eval</code>) and a closed-loop (<code>run</code>) run of "
                f"at least {correlate.MIN_POLICIES} policies; {len(points)} paired here.</p>")
    rows = correlate.correlate(points, n_boot=500)
    table = _table(["open loop", "closed loop", "Spearman [95% CI]", "Pearson [95% CI]"],
                   [[c.open_metric, c.closed_metric,
                     f"{correlate.fmt_corr(c.spearman)} {correlate.fmt_corr_ci(c.spearman_ci)}",
                     f"{correlate.fmt_corr(c.pearson)} {correlate.fmt_corr_ci(c.pearson_ci)}"] for c in rows])
    png = correlate.scatter_png_bytes(points, rows)
    names = ", ".join(_e(p.label) for p in points)
    return (f"<p>{len(points)} policies: {names}. Intervals bootstrap over policies.</p>{table}"
            f"{_img(png_uri(png), 'open-loop against closed-loop metrics, one point per policy')}")


def _log_runs(runs: list[RunData], log) -> None:
    for r in runs:
        log(f"report: {r.path}: {r.kind}, {len(r.rows)} row(s)" + (f", {len(r.skipped)} skipped" if r.skipped else ""))
        for s in r.skipped:
            log(f"report: {r.path}/results.jsonl: skipped {s}")
        for n in r.notes:
            log(f"report: {r.path}: {n}")


NO_CLOSED = "<p class='muted'>No closed-loop runs.</p>"


def _sections(runs: list[RunData], closed: list[RunData], opened: list[RunData], dirs: list[Path], out_path: Path,
              pics: _Pictures, gallery_max: int, failures_max: int, trajectories_max: int) -> dict[str, str]:
    """Every section's HTML by element id (closed loop first, then open loop, then the rest)."""
    sec: dict[str, str] = {}
    chart_imgs: list[tuple[str, bytes]] = []
    if closed:
        sec["summary-closed-loop"] = closed_loop_tables(closed)
        chart_imgs += closed_loop_charts(closed)
        sec["gallery"], sec["failures"], sec["trajectories"], sec["timelines"] = _closed_sections(
            closed, pics, gallery_max, failures_max, trajectories_max)
    else:
        sec["summary-closed-loop"] = sec["trajectories"] = sec["timelines"] = NO_CLOSED
    if opened:
        sec["summary-open-loop"] = open_loop_tables(opened)
        chart_imgs += open_loop_charts(opened)
        og, of = _open_sections(opened, pics, gallery_max, failures_max)
        sec["gallery"] = sec.get("gallery", "") + ("<h3>Open loop</h3>" if closed else "") + og
        sec["failures"] = sec.get("failures", "") + ("<h3>Open loop</h3>" if closed else "") + of
    else:
        sec["summary-open-loop"] = "<p class='muted'>No open-loop runs.</p>"
    if not closed and not opened:
        sec["gallery"] = sec["failures"] = "<p class='muted'>No usable rows.</p>"
    sec["charts"] = ("<div class='grid'>" + "".join(f"<div>{_img(png_uri(png), name)}</div>" for name, png in chart_imgs)
                     + "</div>") if chart_imgs else "<p class='muted'>Nothing to chart.</p>"
    sec["correlation"] = _correlation_section(dirs)
    sec["videos"] = _videos_section(runs, out_path)
    sec["skipped"] = _skipped_section(runs, pics.problems)
    return sec


HEADS = [("summary-closed-loop", "Closed loop: summary"), ("summary-open-loop", "Open loop: summary"),
         ("charts", "Charts by type and family"), ("gallery", "Gallery"), ("failures", "Failures by outcome"),
         ("trajectories", "Trajectories"), ("timelines", "Timelines"),
         ("correlation", "Open loop against closed loop"), ("videos", "Videos"),
         ("skipped", "Skipped rows and problems")]


def _page(title: str, runs: list[RunData], sec: dict[str, str], open_first: bool) -> str:
    """The whole page: title, what it was built from, a navigation line and the sections."""
    meta = "; ".join(f"{_e(r.label)}: {_e(r.kind)}, {len(r.rows)} rows from <code>{_e(r.path)}</code>" for r in runs)
    order = [HEADS[1], HEADS[0]] + HEADS[2:] if open_first else HEADS
    nav = " &middot; ".join(f'<a href="#{k}">{_e(v)}</a>' for k, v in order)
    body = "\n".join(f'<section id="{k}"><h2>{_e(v)}</h2>\n{sec[k]}\n</section>' for k, v in order)
    stamp = time.strftime("%Y-%m-%d %H:%M:%S")
    return (f"<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'><title>{_e(title)}</title>"
            f"<meta name='viewport' content='width=device-width, initial-scale=1'><style>{CSS}</style></head>"
            f"<body><h1>{_e(title)}</h1><p class='muted'>{meta}. Built {stamp} from the rows only "
            f"(results.jsonl is the source of truth; frames are re-rendered deterministically).</p>"
            f"<p>{nav}</p>\n{body}\n{IMAGE_CHECK_JS}</body></html>\n")


def build_report(run_dirs, out: str | Path | None = None, *, title: str | None = None, gallery_max: int = 24,
                 failures_max: int = 8, trajectories_max: int = 60, width: int = 480, quiet: bool = False,
                 log=None) -> ReportResult:
    """Write the HTML report of one run, or a side-by-side comparison of
    several, from their `results.jsonl` rows. Returns where it went and what
    was skipped. Raises ValueError (one line) for a path that is not a run."""
    t0 = time.perf_counter()
    log = log or (lambda msg: None if quiet else print(msg, file=sys.stderr))
    if isinstance(run_dirs, (str, Path)):
        run_dirs = [run_dirs]
    dirs = [Path(d) for d in run_dirs]
    if not dirs:
        raise InputError("no run directory given")
    runs = [load_run(d) for d in dirs]
    _unique_names(runs)
    out_path = Path(out) if out is not None else _default_out(dirs)
    if not out_path.parent.exists():
        raise InputError(f"{out_path}: directory {out_path.parent} does not exist")
    _log_runs(runs, log)
    pics = _Pictures(width, quiet, log)
    closed = [r for r in runs if r.kind == CLOSED and r.rows]
    opened = [r for r in runs if r.kind == OPEN and r.rows]
    sec = _sections(runs, closed, opened, dirs, out_path, pics, gallery_max, failures_max, trajectories_max)
    title = title or ("sim-eval report: " + ", ".join(r.label for r in runs))
    page = _page(title, runs, sec, open_first=bool(opened) and not closed)
    tmp = out_path.with_name(out_path.name + ".tmp")
    tmp.write_text(page, encoding="utf-8")
    os.replace(tmp, out_path)
    n_img = page.count("<img ")
    log(f"report: wrote {out_path} ({n_img} images, {len(page) / 1e6:.1f} MB)")
    return ReportResult(out_path, runs, n_img, time.perf_counter() - t0, pics.problems)
