"""`sim-eval compare RUN_A RUN_B`: a paired, per-episode comparison of two
closed-loop runs of the same episodes.

Per outcome class (reach on target episodes, decline on no-target episodes,
collision on all): wins (B right where A was wrong), losses, ties, each
run's rate, the difference B - A with a seeded bootstrap 95% interval over
the paired episodes, and an exact McNemar p-value (two-sided binomial test on
the discordant pairs). Runs over different episode sets are refused.
"""
from __future__ import annotations

import html
import os
from dataclasses import asdict, dataclass
from pathlib import Path

from sim_eval.errors import UserError
from sim_eval.metrics.intervals import bootstrap_paired_difference, fmt_ci, mcnemar_exact
from sim_eval.report.runs import CLOSED, RESULTS_FILE

CLASSES = ("reach", "decline", "collision")


@dataclass(frozen=True)
class PairedClass:
    """One outcome class over the paired episodes it applies to."""

    name: str
    n: int
    wins: int                  # B right, A wrong
    losses: int                # A right, B wrong
    ties: int
    rate_a: float | None       # percent of episodes where the class's event happened
    rate_b: float | None
    diff: float | None         # rate_b - rate_a, points
    diff_ci: list[float] | None
    p_value: float | None      # exact McNemar


@dataclass(frozen=True)
class Change:
    """An episode whose outcome differs between the runs."""

    id: str
    type: str
    outcome_a: str | None
    outcome_b: str | None


@dataclass(frozen=True)
class Comparison:
    run_a: str
    run_b: str
    n: int
    classes: tuple[PairedClass, ...]
    changed: tuple[Change, ...]

    def as_dict(self) -> dict:
        return {"run_a": self.run_a, "run_b": self.run_b, "n": self.n,
                "classes": {c.name: asdict(c) for c in self.classes},
                "changed": [asdict(c) for c in self.changed]}


def _event(name: str, row: dict) -> bool:
    """Whether the class's event happened in the episode (reach, decline: good; collision: bad)."""
    oc = row.get("outcome")
    return {"reach": oc == "success", "decline": oc == "declined", "collision": oc == "collision"}[name]


def _applies(name: str, row: dict) -> bool:
    target = row.get("type") != "no-target"
    return {"reach": target, "decline": not target, "collision": True}[name]


def paired_class(name: str, pairs: list[tuple[dict, dict]]) -> PairedClass:
    sel = [(a, b) for a, b in pairs if _applies(name, a)]
    ea = [_event(name, a) for a, _ in sel]
    eb = [_event(name, b) for _, b in sel]
    good = name != "collision"               # the event is what a run should do (reach, decline), or avoid
    wins = sum(1 for x, y in zip(ea, eb) if x != y and y == good)
    losses = sum(1 for x, y in zip(ea, eb) if x != y and x == good)
    n = len(sel)
    rate = lambda e: None if n == 0 else 100.0 * sum(e) / n  # noqa: E731
    ci = bootstrap_paired_difference([100.0 * x for x in ea], [100.0 * y for y in eb]) if n else None
    return PairedClass(name, n, wins, losses, n - wins - losses, rate(ea), rate(eb),
                       None if n == 0 else rate(eb) - rate(ea), ci,
                       None if n == 0 else mcnemar_exact(wins, losses))


def compare_rows(rows_a: dict, rows_b: dict, run_a: str = "A", run_b: str = "B") -> Comparison:
    """Compare two runs' rows ({id: row}); UserError unless both hold the same episodes."""
    only_a, only_b = sorted(set(rows_a) - set(rows_b)), sorted(set(rows_b) - set(rows_a))
    if only_a or only_b or not rows_a:
        example = (only_a or only_b or ["-"])[0]
        raise UserError(f"compare: the runs do not hold the same episodes ({len(only_a)} only in {run_a}, "
                        f"{len(only_b)} only in {run_b}, e.g. {example}); compare runs of one suite and draw")
    ids = list(rows_a)
    mismatch = [i for i in ids if rows_a[i].get("type") != rows_b[i].get("type")]
    if mismatch:
        raise UserError(f"compare: episode {mismatch[0]} is {rows_a[mismatch[0]].get('type')} in {run_a} but "
                        f"{rows_b[mismatch[0]].get('type')} in {run_b}: not the same episodes")
    pairs = [(rows_a[i], rows_b[i]) for i in ids]
    changed = tuple(Change(i, str(rows_a[i].get("type")), rows_a[i].get("outcome"), rows_b[i].get("outcome"))
                    for i in ids if rows_a[i].get("outcome") != rows_b[i].get("outcome"))
    return Comparison(run_a, run_b, len(ids), tuple(paired_class(c, pairs) for c in CLASSES), changed)


def read_closed_rows(run_dir) -> dict:
    """{id: row} of a closed-loop run directory (its good rows); UserError if it is none."""
    from sim_eval.runid import scan_rows
    results = Path(run_dir) / RESULTS_FILE
    if not results.is_file():
        raise UserError(f"compare: {run_dir}: no {RESULTS_FILE} (not a run directory)")
    rows, _ = scan_rows(results, CLOSED, None)
    if not rows:
        raise UserError(f"compare: {run_dir}: no closed-loop rows in {RESULTS_FILE}")
    return rows


def compare_runs(run_a, run_b) -> Comparison:
    return compare_rows(read_closed_rows(run_a), read_closed_rows(run_b), str(run_a), str(run_b))


def format_comparison(c: Comparison, max_changed: int = 50) -> str:
    lines = [f"paired comparison over {c.n} episodes: A = {c.run_a}, B = {c.run_b}",
             f"{'class':10s} {'n':>4s} {'B wins':>7s} {'B losses':>9s} {'ties':>5s} {'A %':>6s} {'B %':>6s} "
             f"{'B - A [95% CI]':>24s} {'McNemar p':>10s}"]
    for k in c.classes:
        if not k.n:
            continue
        lines.append(f"{k.name:10s} {k.n:>4d} {k.wins:>7d} {k.losses:>9d} {k.ties:>5d} {k.rate_a:>6.1f} "
                     f"{k.rate_b:>6.1f} {fmt_ci(k.diff, k.diff_ci):>24s} {k.p_value:>10.4f}")
    lines.append("(collision: a win is B avoiding a collision A had)")
    lines.append(f"changed episodes: {len(c.changed)}")
    for ch in c.changed[:max_changed]:
        lines.append(f"  {ch.id:28s} {ch.type:14s} {ch.outcome_a} -> {ch.outcome_b}")
    if len(c.changed) > max_changed:
        lines.append(f"  ... {len(c.changed) - max_changed} more (--json lists all)")
    return "\n".join(lines)


def write_comparison_html(c: Comparison, path) -> Path:
    """A page with the table and the changed episodes, linked to each run's report (report.html#traj-ID)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    e = html.escape

    def link(run: str, sid: str) -> str:
        rel = os.path.relpath(Path(run) / "report.html", path.parent)
        return f'<a href="{e(rel)}#traj-{e(sid)}">{e(run)}</a>'

    head = "".join(f"<th>{h}</th>" for h in ("class", "n", "B wins", "B losses", "ties", "A %", "B %",
                                             "B - A [95% CI]", "McNemar p"))
    body = "".join(f"<tr><td>{k.name}</td><td>{k.n}</td><td>{k.wins}</td><td>{k.losses}</td><td>{k.ties}</td>"
                   f"<td>{k.rate_a:.1f}</td><td>{k.rate_b:.1f}</td><td>{e(fmt_ci(k.diff, k.diff_ci))}</td>"
                   f"<td>{k.p_value:.4f}</td></tr>" for k in c.classes if k.n)
    changed = "".join(f"<tr><td>{e(ch.id)}</td><td>{e(ch.type)}</td><td>{e(str(ch.outcome_a))} "
                      f"({link(c.run_a, ch.id)})</td><td>{e(str(ch.outcome_b))} ({link(c.run_b, ch.id)})</td></tr>"
                      for ch in c.changed)
    path.write_text(f"<!doctype html><meta charset='utf-8'><title>sim-eval compare</title>"
                    f"<h1>Paired comparison ({c.n} episodes)</h1><p>A = {e(c.run_a)}<br>B = {e(c.run_b)}</p>"
                    f"<table border=1 cellpadding=4><tr>{head}</tr>{body}</table>"
                    f"<h2>Changed episodes ({len(c.changed)})</h2><table border=1 cellpadding=4>"
                    f"<tr><th>episode</th><th>type</th><th>A</th><th>B</th></tr>{changed}</table>")
    return path
