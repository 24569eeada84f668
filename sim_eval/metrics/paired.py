"""Paired counterfactual metrics: over the rows of one run, grouped by the
`pair` each row carries (`{id, role}`, from the scenario's `pair`).

An episode is answered correctly when a target episode ends in `success` and a
no-target one in `declined`. A pair counts only when both of its episodes are
correct: stricter than either rate alone (a policy that always stops, or never
does, scores 0 on every attribute pair).
"""
from __future__ import annotations

from collections import defaultdict

TWIN_ROLES = ("attribute", "relation")


def episode_correct(row: dict) -> bool:
    return row.get("outcome") == ("declined" if row.get("type") == "no-target" else "success")


def pair_groups(rows: list[dict]) -> dict[str, dict[str, dict]]:
    """pair id -> role -> row (rows without a pair are left out)."""
    groups: dict[str, dict[str, dict]] = defaultdict(dict)
    for r in rows:
        p = r.get("pair")
        if isinstance(p, dict) and p.get("id"):
            groups[p["id"]][p.get("role", "target")] = r
    return dict(groups)


def _share(hits: int, n: int) -> float | None:
    return None if n == 0 else round(100.0 * hits / n, 2)


def paired_summary(rows: list[dict]) -> dict:
    """Per twin role: pairs (target + twin) and the percent answered both correctly, with
    each side's own rate beside it; `all_correct_rate`: groups whose every episode is correct."""
    groups = pair_groups(rows)
    out: dict = {"groups": len(groups)}
    for role in TWIN_ROLES:
        pairs = [(g["target"], g[role]) for g in groups.values() if "target" in g and role in g]
        out[role] = {"pairs": len(pairs),
                     "both_correct_rate": _share(sum(episode_correct(a) and episode_correct(b) for a, b in pairs),
                                                 len(pairs)),
                     "target_correct_rate": _share(sum(episode_correct(a) for a, _ in pairs), len(pairs)),
                     "twin_correct_rate": _share(sum(episode_correct(b) for _, b in pairs), len(pairs))}
    full = [g for g in groups.values() if "target" in g and all(r in g for r in TWIN_ROLES)]
    out["all_correct_rate"] = _share(sum(all(episode_correct(r) for r in g.values()) for g in full), len(full))
    return out
