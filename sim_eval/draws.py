"""Suite draws on the command line: `core` (the shipped file, draw 0),
`core@7` (a fresh deterministic draw of the same builder), `core@1-3` or
`core@1,4` (several, pooled into one run), `core@test` (the documented test
draws, suites.TEST_DRAWS) and `--draws 1-5` with `--suite core`.

A run over several draws holds every draw's episodes (ids carry the draw,
`core-d7-000`), so its summary is that of the pooled rows; `by_draw` and
`mean_over_draws` give each draw's figures and their mean.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from envs.draws import DEV_DRAW, draw_of
from envs.scenario_file import load_episodes
from sim_eval.errors import UserError
from sim_eval.suites import SUITES, TEST_DRAWS, build_suite, suite_path

MAX_DRAW = 10**9


@dataclass(frozen=True)
class SuiteRef:
    """A suite by name and draws, or a scenario file (draws empty)."""

    name: str
    draws: tuple[int, ...] = ()

    @property
    def is_file(self) -> bool:
        return not self.draws

    @property
    def label(self) -> str:
        """What the run identity records: `core` for draw 0, `core@7`, `core@1,2,3`; a file as given."""
        if self.is_file or self.draws == (DEV_DRAW,):
            return self.name
        return f"{self.name}@{','.join(str(d) for d in self.draws)}"


def parse_draws(text: str, flag: str = "--draws") -> tuple[int, ...]:
    """`7`, `1-5`, `1,4,9`, `1-3,7` or `test` as a sorted tuple of distinct draws."""
    text = str(text).strip()
    if text == "test":
        return TEST_DRAWS
    if text == "dev":
        return (DEV_DRAW,)
    out: set[int] = set()
    for part in text.split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if not m:
            raise UserError(f"{flag} {text!r}: expected draws like 7, 1-5, 1,4,9 or test")
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        if hi < lo or hi > MAX_DRAW or hi - lo > 1000:
            raise UserError(f"{flag} {text!r}: a range must go up, within 0-{MAX_DRAW}, at most 1000 draws")
        out.update(range(lo, hi + 1))
    return tuple(sorted(out))


def parse_suite(text: str, draws: str | None = None) -> SuiteRef:
    """`--suite TEXT [--draws D]` as a SuiteRef (a file path cannot take draws)."""
    name, at, spec = str(text).partition("@")
    is_builder = name in SUITES and Path(text).suffix not in (".yaml", ".yml", ".json")
    if at and is_builder:
        if draws is not None:
            raise UserError(f"--suite {text} --draws {draws}: give the draws once")
        return SuiteRef(name, parse_draws(spec, f"--suite {name}@"))
    if draws is not None:
        if not is_builder:
            raise UserError(f"--draws {draws}: needs a suite builder ({', '.join(SUITES)}), not {text!r}")
        return SuiteRef(name, parse_draws(draws))
    if is_builder:
        return SuiteRef(name, (DEV_DRAW,))
    suite_path(text)            # unknown names fail here, in one line
    return SuiteRef(text)


def load_suite(ref: SuiteRef, episodes: int | None = None) -> list:
    """The episodes of `ref`; with several draws, the first `episodes` of each draw, draw after draw.
    Draw 0 is read from the shipped file (the same episodes as build_suite(name, 0))."""
    if ref.is_file or ref.draws == (DEV_DRAW,):
        return load_episodes(suite_path(ref.name), episodes)
    specs = []
    for d in ref.draws:
        specs += (load_episodes(suite_path(ref.name), episodes) if d == DEV_DRAW
                  else build_suite(ref.name, d, limit=episodes))
    return specs


def split_label(label: str | None) -> tuple[str | None, tuple[int, ...]]:
    """(suite name or file, draws) of a run identity's suite label."""
    if label is None:
        return None, ()
    name, at, spec = str(label).partition("@")
    if at and name in SUITES:
        return name, parse_draws(spec)
    return str(label), ()


RATES = ("goal_reach_rate", "decline_rate", "collision_rate", "false_stop_rate", "goal_reach_rate_solvable")


def draw_breakdown(rows: list[dict], group) -> dict:
    """{} for rows of one draw; else `by_draw` (each draw's `group(rows)`) and
    `mean_over_draws` (each rate's mean over the draws that have it, its
    min and max)."""
    draws = sorted({draw_of(r.get("id", "")) for r in rows})
    if len(draws) < 2:
        return {}
    by = {str(d): group([r for r in rows if draw_of(r.get("id", "")) == d]) for d in draws}
    mean = {}
    for k in RATES:
        vals = [g[k] for g in by.values() if g.get(k) is not None]
        mean[k] = None if not vals else sum(vals) / len(vals)
        mean[f"{k}_range"] = None if not vals else [min(vals), max(vals)]
    mean["draws"] = draws
    return {"by_draw": by, "mean_over_draws": mean}
