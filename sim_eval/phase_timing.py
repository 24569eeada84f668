"""Where a closed-loop episode's wall time goes: each lap charges the time
since the previous one to a phase, so the phases add up to the episode."""
from __future__ import annotations

import time

PHASES = ("sim", "render", "policy", "control", "scoring")
ROW_FIELDS = tuple(f"{p}_ms" for p in PHASES)


class PhaseClock:
    """Milliseconds per phase of one episode, from one running clock."""

    def __init__(self) -> None:
        self.start = self.last = time.perf_counter()
        self.ms = dict.fromkeys(PHASES, 0.0)

    def lap(self, phase: str) -> float:
        """Charge the time since the last lap to `phase`; returns it (ms)."""
        now = time.perf_counter()
        d = (now - self.last) * 1000
        self.ms[phase] += d
        self.last = now
        return d

    def wall_s(self) -> float:
        return self.last - self.start

    def fields(self) -> dict:
        """Row fields: `<phase>_ms` and `wall_s` (up to the last lap)."""
        return {"wall_s": round(self.wall_s(), 4), **{f"{p}_ms": round(v, 3) for p, v in self.ms.items()}}


def phase_split(rows: list[dict], io_ms: float = 0.0) -> dict:
    """Per-phase milliseconds (total and per episode) and shares of the
    episodes' wall time (their `wall_s` plus the row writes, `io_ms`), and how
    far the phases' sum is from that wall time."""
    n = max(1, len(rows))
    ms = {p: sum(float(r.get(f"{p}_ms") or 0.0) for r in rows) for p in PHASES}
    ms["io"] = float(io_ms)
    wall_ms = 1000.0 * sum(float(r.get("wall_s") or 0.0) for r in rows) + float(io_ms)
    total = sum(ms.values())
    return {"phase_ms": {p: round(v, 1) for p, v in ms.items()},
            "phase_ms_per_episode": {p: round(v / n, 2) for p, v in ms.items()},
            "phase_share_percent": {p: (round(100.0 * v / wall_ms, 2) if wall_ms > 0 else None) for p, v in ms.items()},
            "wall_ms": round(wall_ms, 1), "phases_over_wall": round(total / wall_ms, 4) if wall_ms > 0 else None,
            "harness_share_percent": round(100.0 * (wall_ms - ms["policy"]) / wall_ms, 2) if wall_ms > 0 else None}
