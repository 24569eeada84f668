"""Stress condition names (design section 13): `NAME[:SEVERITY]`, severity
1-5 (3 when omitted), several combined with `+`.

`parse_stress` turns the CLI's `--stress` values into a `Stress` (a tuple of
`Condition`s); a bad name or severity is a UserError naming the field and what
is allowed. Canonical text (`gaussian_noise:3`, `text_only`) is what run.json
and every row record."""
from __future__ import annotations

from dataclasses import dataclass

from sim_eval.errors import UserError

SEVERITIES = (1, 2, 3, 4, 5)
DEFAULT_SEVERITY = 3

# sensor corruptions of the RGB the policy receives (sim_eval.stress.corruptions)
PIXEL = ("gaussian_noise", "shot_noise", "motion_blur", "defocus_blur", "brightness", "low_light", "contrast",
         "jpeg_compression", "color_quantization", "pixelate", "lens_dirt")
FRAME = ("camera_crash", "frame_lost", "rolling_latency")          # whole frames: black, repeated, old
SENSOR = PIXEL + FRAME
TEMPORAL = ("frame_lost", "rolling_latency")                       # need a frame history: closed loop only
INSTRUCTION = ("typos", "casing", "fillers", "homophones")         # sim_eval.stress.text
CONTROL = ("text_only", "shuffled_image")                          # no severity
APPEARANCE = ("dusk", "night", "fog", "rain", "sun_glare")          # scene appearance (envs.appearance)
CAMERA = ("camera_mount",)          # the camera's mount and FOV drawn per episode (sim_eval.stress.camera); GT follows
KNOWN = APPEARANCE + SENSOR + CAMERA + INSTRUCTION + CONTROL
NOT_YET = ("day",)


@dataclass(frozen=True)
class Condition:
    """One stress condition; severity is None for the controls."""

    name: str
    severity: int | None = DEFAULT_SEVERITY

    def __post_init__(self) -> None:
        if self.name not in KNOWN:
            raise UserError(_unknown(self.name))
        if self.name in CONTROL:
            if self.severity is not None:
                raise UserError(f"--stress {self.name}:{self.severity}: {self.name} takes no severity")
        elif isinstance(self.severity, bool) or self.severity not in SEVERITIES:
            raise UserError(f"--stress {self.name}:{self.severity}: severity must be an integer 1-5")

    @property
    def kind(self) -> str:
        return ("instruction" if self.name in INSTRUCTION else "control" if self.name in CONTROL
                else "appearance" if self.name in APPEARANCE else "camera" if self.name in CAMERA else "sensor")

    def __str__(self) -> str:
        return self.name if self.severity is None else f"{self.name}:{self.severity}"


@dataclass(frozen=True)
class Stress:
    """The conditions of one run, applied in the order given (empty: clean)."""

    conditions: tuple[Condition, ...] = ()

    def __post_init__(self) -> None:
        names = [c.name for c in self.conditions]
        for n in names:
            if names.count(n) > 1:
                raise UserError(f"--stress: {n} is given twice; give each condition once")
        if "text_only" in names and "shuffled_image" in names:
            raise UserError("--stress: text_only and shuffled_image replace the same frame; give one of them")
        if "night" in names and "sun_glare" in names:
            raise UserError("--stress: sun_glare at night makes no sense (no sun); allowed with dusk or by day")
        if "night" in names and "dusk" in names:
            raise UserError("--stress: night and dusk are both a time of day; give one of them")

    @property
    def labels(self) -> tuple[str, ...]:
        """Canonical text of each condition, as recorded in run.json and rows."""
        return tuple(str(c) for c in self.conditions)

    @property
    def label(self) -> str:
        return "+".join(self.labels) or "clean"

    def has(self, name: str) -> bool:
        return any(c.name == name for c in self.conditions)

    def severity(self, name: str) -> int | None:
        return next((c.severity for c in self.conditions if c.name == name), None)

    @property
    def temporal(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.conditions if c.name in TEMPORAL)

    def __bool__(self) -> bool:
        return bool(self.conditions)


def _unknown(name: str) -> str:
    if name in NOT_YET:
        return f"--stress {name}: day is the clean condition (no --stress); allowed: {', '.join(KNOWN)}"
    return f"--stress {name!r}: unknown stress condition; allowed: {', '.join(KNOWN)}"


def parse_condition(text: str) -> Condition:
    """`NAME[:SEVERITY]` as a Condition."""
    text = str(text).strip()
    name, sep, sev = text.partition(":")
    name = name.strip().replace("-", "_")
    if not name:
        raise UserError(f"--stress {text!r}: expected NAME[:SEVERITY], e.g. gaussian_noise:3")
    if name not in KNOWN:
        raise UserError(_unknown(name))
    if not sep:
        return Condition(name, None if name in CONTROL else DEFAULT_SEVERITY)
    try:
        level = int(sev.strip())
    except ValueError:
        raise UserError(f"--stress {text}: severity must be an integer 1-5") from None
    return Condition(name, level)


def parse_stress(values) -> Stress:
    """Repeated `--stress` values, each `A[:S][+B[:S]...]`, as one Stress (all combined)."""
    if isinstance(values, Stress):
        return values
    if isinstance(values, str):
        values = [values]
    conds = []
    for v in values or []:
        for part in str(v).split("+"):
            conds.append(parse_condition(part))
    return Stress(tuple(conds))


def parse_condition_list(values) -> list[Stress]:
    """`stress --conditions`: each value one condition set (`A:S+B`), comma-separated or repeated."""
    out = []
    for v in values or []:
        for item in str(v).split(","):
            if item.strip():
                out.append(parse_stress([item]))
    return out


def default_conditions(closed_loop: bool) -> list[Stress]:
    """Every sensor corruption at severities 1, 3 and 5 (the temporal ones in
    closed loop only), then dusk, night, fog and rain at severity 3, then
    (closed loop) camera_mount at 3 and 5."""
    names = [n for n in SENSOR if closed_loop or n not in TEMPORAL]
    return ([Stress((Condition(n, s),)) for n in names for s in (1, 3, 5)]
            + [Stress((Condition(n, 3),)) for n in ("dusk", "night", "fog", "rain")]
            + ([Stress((Condition("camera_mount", s),)) for s in (3, 5)] if closed_loop else []))


def appearance_of(stress: Stress):
    """The scene appearance the conditions ask for (None: clear day)."""
    from envs.appearance import Appearance
    kw = {}
    for c in stress.conditions:
        if c.name in ("dusk", "night"):
            kw.update(time_of_day=c.name, darkness=(c.severity - 1) / 4.0)
        elif c.name in APPEARANCE:
            kw[c.name] = c.severity / 5.0
    return Appearance(**kw) if kw else None
