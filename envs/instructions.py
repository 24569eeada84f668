"""Templated navigation instructions and the resolver that reads them back.

An instruction names a verb, a relation and one landmark descriptor:
"Pull up right next to the pedestrian on the left." The descriptor is a
`Descriptor` (category, colour, side, place, ordinal); it may match zero, one
or several landmarks of a scene (`matching_landmarks`), which is what makes a
sample no-, single- or multi-target.

Three phrasing sets exist. "base" is used by the train / val / test splits;
"paraphrase" (the `test-paraphrase` split) uses other templates and other
synonyms for verbs, relations, categories, places, sides and ordinals, none of
which ever occurs in a base instruction, to measure generalisation beyond the
templates. "augment" is for training only (text augmentation of the train
split): the base phrases plus a third set of synonyms and templates, none of
whose words is a paraphrase-only word (tests check this), so that a model
learns that many wordings mean one thing without ever seeing the held-out ones. `parse_instruction` understands both: it finds the closed-vocabulary
phrases (longest first, on word boundaries) wherever they stand, so it does not
depend on a template's word order.

Descriptor places are about how a landmark stands, not the raw layout field:
`parked` (a vehicle in a parking lane or a bay), `road` (a person, cyclist or
cone standing in the parking lane), `curb`, `sidewalk`, `bay` (a non-vehicle in
a parking bay). `landmark_place(category, place)` maps a landmark to it.

Ordinals count from the ego along the road (nearest first) among the landmarks
matching the rest of the descriptor: "the second car on the right".
"""
from __future__ import annotations

import re
from dataclasses import dataclass, fields, replace

import numpy as np

from envs.errors import InputError
from envs.families.parking import bay_center_x
from envs.fastrng import pick
from envs.vocab import CATEGORIES, COLORS, DEFAULT_PLACE, RELATIONS, SIDES, VEHICLE_CATEGORIES

PHRASINGS = ("base", "paraphrase", "augment")
DESCRIPTOR_PLACES = ("parked", "road", "curb", "sidewalk", "bay")
PEOPLE = ("pedestrian", "cyclist")
MAX_ORDINAL = 3


@dataclass(frozen=True)
class Descriptor:
    """What an instruction says about its landmark. None = not specified."""

    category: str
    color: str | None = None
    side: str | None = None
    place: str | None = None      # one of DESCRIPTOR_PLACES
    ordinal: int | None = None    # 1-based, nearest first, among matches of the rest

    def __post_init__(self):
        if self.category not in CATEGORIES:
            raise ValueError(f"descriptor category {self.category!r}; allowed: {', '.join(CATEGORIES)}")
        if self.color is not None and self.color not in COLORS:
            raise ValueError(f"descriptor color {self.color!r}; allowed: {', '.join(COLORS)}")
        if self.side is not None and self.side not in SIDES:
            raise ValueError(f"descriptor side {self.side!r}; allowed: {', '.join(SIDES)}")
        if self.place is not None and self.place not in DESCRIPTOR_PLACES:
            raise ValueError(f"descriptor place {self.place!r}; allowed: {', '.join(DESCRIPTOR_PLACES)}")
        if self.ordinal is not None and not (1 <= self.ordinal <= MAX_ORDINAL):
            raise ValueError(f"descriptor ordinal {self.ordinal!r}; allowed: 1 to {MAX_ORDINAL}")

    def without_ordinal(self) -> "Descriptor":
        return replace(self, ordinal=None)

    def specified(self) -> tuple[str, ...]:
        """Names of the attributes it specifies (category always)."""
        return tuple(f.name for f in fields(self) if getattr(self, f.name) is not None)

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: dict) -> "Descriptor":
        return cls(**{f.name: d.get(f.name) for f in fields(cls)})


# ---------------------------------------------------------------------------
# Vocabulary per phrasing set. Every phrase of the paraphrase set is absent
# from every base instruction (tests check this on generated text).
# ---------------------------------------------------------------------------

VERBS = {
    "base": ("park", "stop", "pull up", "pull over", "wait", "drop me off", "pull in", "stop the car",
             "park the car", "pull the car over", "park up", "stop for a moment"),
    "paraphrase": ("bring the car to a halt", "come to a stop", "let me out", "set me down", "halt",
                   "bring us to a standstill", "pause", "let us off"),
    "augment": ("park", "stop", "pull up", "pull over", "wait", "pull in", "park up", "draw up", "pull aside",
                "stop here", "park here", "wait here", "stop off", "leave me", "park it", "drop me"),
}

RELATION_PHRASES = {
    "base": {
        "behind": ("behind", "right behind", "directly behind"),
        "in_front_of": ("in front of", "right in front of", "ahead of"),
        "left_of": ("to the left of", "on the left side of"),
        "right_of": ("to the right of", "on the right side of"),
        "next_to": ("next to", "right next to", "beside", "alongside"),
    },
    "paraphrase": {
        "behind": ("just before", "short of", "on the near side of"),
        "in_front_of": ("just past", "beyond", "on the far side of"),
        "left_of": ("on the left-hand side of", "just left of"),
        "right_of": ("on the right-hand side of", "just right of"),
        "next_to": ("at the side of", "adjacent to", "level with", "by the side of"),
    },
    "augment": {
        "behind": ("behind", "at the back of", "to the rear of", "in back of", "a little behind", "close behind",
                   "back from"),
        "in_front_of": ("in front of", "ahead of", "at the front of", "forward of", "a little ahead of",
                        "up ahead of", "after", "in advance of"),
        "left_of": ("to the left of", "left of", "at the left of", "to the left side of", "leftward of"),
        "right_of": ("to the right of", "right of", "at the right of", "to the right side of", "rightward of"),
        "next_to": ("next to", "beside", "close to", "alongside of", "abreast of", "even with", "parallel to",
                    "side by side with"),
    },
}

CATEGORY_PHRASES = {
    "base": {"car": ("car",), "truck": ("truck",), "bus": ("bus",), "van": ("van",),
             "pedestrian": ("pedestrian",), "cyclist": ("cyclist",), "cone": ("cone",)},
    "paraphrase": {"car": ("automobile", "sedan", "hatchback"), "truck": ("lorry",), "bus": ("coach",), "van": ("minivan",),
                   "pedestrian": ("person", "passer-by"), "cyclist": ("bike rider", "bicycle rider"),
                   "cone": ("traffic cone", "pylon")},
    "augment": {"car": ("car", "motorcar", "passenger car", "family car"),
                "truck": ("truck", "big rig", "freight truck", "semi truck"),
                "bus": ("bus", "city bus", "omnibus", "transit bus"), "van": ("van", "delivery van", "panel van"),
                "pedestrian": ("pedestrian", "walker", "someone on foot"),
                "cyclist": ("cyclist", "bicyclist", "pedal cyclist"),
                "cone": ("cone", "road cone", "safety cone", "marker cone")},
}

COLOR_WORDS = {  # what a colour is called
    "base": {c: (c,) for c in COLORS},
    "paraphrase": {**{c: (c,) for c in COLORS}, "silver": ("grey", "gray")},
    "augment": {**{c: (c,) for c in COLORS}, "silver": ("silver", "silvery")},
}

# how a colour attaches to a noun: vehicles / cones vs people ("{c}" = colour word)
COLOR_PATTERNS = {
    "base": {"object": ("{c} {n}",), "person": ("{n} in {c}", "{n} wearing {c}")},
    "paraphrase": {"object": ("{c}-coloured {n}", "{n} painted {c}"),
                   "person": ("{n} dressed in {c}", "{n} with a {c} top")},
    "augment": {"object": ("{c} {n}", "{n} that is {c}", "{n} in {c}"),
                "person": ("{n} in {c}", "{n} in a {c} shirt", "{n} clad in {c}")},
}

SIDE_PHRASES = {
    "base": {"left": ("on the left", "on the left side"), "right": ("on the right", "on the right side")},
    "paraphrase": {"left": ("on your left", "to your left", "on the left-hand side"),
                   "right": ("on your right", "to your right", "on the right-hand side")},
    "augment": {"left": ("on the left", "off to the left", "over on the left", "to the left"),
                "right": ("on the right", "off to the right", "over on the right", "to the right")},
}

# place phrases; "parked" / "stationary" go before the noun, the others after it
PLACE_PHRASES = {
    "base": {"parked": ("parked",), "road": ("on the road", "in the street"), "curb": ("on the curb", "by the curb"),
             "sidewalk": ("on the sidewalk",), "bay": ("in a parking bay",)},
    "paraphrase": {"parked": ("stationary",), "road": ("in the roadway", "in the carriageway"),
                   "curb": ("at the kerb",), "sidewalk": ("on the pavement", "on the footpath"),
                   "bay": ("in a parking space",)},
    "augment": {"parked": ("parked", "stopped"), "road": ("on the road", "in the lane", "on the street"),
                "curb": ("on the curb", "along the curb", "at the curb"), "sidewalk": ("on the sidewalk", "on the walkway"),
                "bay": ("in a parking bay", "in a parking spot", "in a parking stall")},
}
PRE_PLACES = ("parked",)

ORDINAL_PHRASES = {
    "base": {1: ("first", "nearest"), 2: ("second",), 3: ("third",)},
    "paraphrase": {1: ("1st", "closest"), 2: ("2nd",), 3: ("3rd",)},
    "augment": {1: ("first", "nearest"), 2: ("second",), 3: ("third",)},
}

# sentence templates: {verb} {rel} {lm}; {Verb}/{Rel} are capitalised
TEMPLATES = {
    "base": (
        "{Verb} {rel} {lm}.",
        "Please {verb} {rel} {lm}.",
        "Can you {verb} {rel} {lm}?",
        "{Verb} {rel} {lm}, please.",
        "I want you to {verb} {rel} {lm}.",
        "Go ahead and {verb} {rel} {lm}.",
        "Let's {verb} {rel} {lm}.",
        "You can {verb} {rel} {lm}.",
        "Okay, {verb} {rel} {lm}.",
        "Alright, {verb} {rel} {lm} now.",
        "When you can, {verb} {rel} {lm}.",
        "Just {verb} {rel} {lm}.",
        "Find a place to {verb} {rel} {lm}.",
    ),
    "paraphrase": (
        "Could you {verb} {rel} {lm}?",
        "Would you {verb} {rel} {lm}?",
        "I'd like you to {verb} {rel} {lm}.",
        "{Verb} {rel} {lm} for me.",
        "Kindly {verb} {rel} {lm}.",
        "See {lm}? {Verb} {rel} it.",
        "Once you reach {lm}, {verb} {rel} it.",
        "Time to {verb}: {rel} {lm}.",
        "{Rel} {lm} - {verb} there.",
        "Please could you {verb} {rel} {lm}?",
        "{Verb} {rel} {lm} if you would.",
        "Head for {lm} and {verb} {rel} it.",
    ),
    "augment": (
        "{Verb} {rel} {lm}.",
        "Please {verb} {rel} {lm}.",
        "{Verb} {rel} {lm}, thanks.",
        "Now {verb} {rel} {lm}.",
        "I need you to {verb} {rel} {lm}.",
        "Make sure to {verb} {rel} {lm}.",
        "Try to {verb} {rel} {lm}.",
        "{Verb} {rel} {lm} right away.",
        "We should {verb} {rel} {lm}.",
        "Look for {lm}; {verb} {rel} that.",
        "My stop is {rel} {lm}.",
        "{Rel} {lm}: {verb} that way.",
    ),
}

# parking family, bay relations: "Park in the spot to the left of the white car."
BAY_FILLERS = {"base": ("in the spot", "in the space"), "paraphrase": ("in the slot", "in the gap"),
               "augment": ("in the spot", "in the bay", "in the empty spot")}
BAY_RELATIONS = ("behind", "in_front_of", "left_of", "right_of")

DETERMINERS = (("the", 0.6), ("a", 0.25), ("", 0.15))


def landmark_place(category: str, place: str | None) -> str:
    """The descriptor place of a landmark from its category and layout place
    (lane | curb | sidewalk | bay; descriptor places pass through)."""
    place = place or DEFAULT_PLACE.get(category, "lane")
    if place in ("lane", "bay", "parked") and category in VEHICLE_CATEGORIES:
        return "parked"
    if place == "lane":
        return "road"
    return place


def phrasing_vocabulary(phrasing: str) -> dict[str, tuple[str, ...]]:
    """Every phrase (lower case) of a phrasing set, by kind; used by tests."""
    _check_phrasing(phrasing)
    out: dict[str, tuple[str, ...]] = {
        "verbs": VERBS[phrasing],
        "relations": tuple(p for ps in RELATION_PHRASES[phrasing].values() for p in ps),
        "categories": tuple(p for ps in CATEGORY_PHRASES[phrasing].values() for p in ps),
        "colors": tuple(p for ps in COLOR_WORDS[phrasing].values() for p in ps),
        "sides": tuple(p for ps in SIDE_PHRASES[phrasing].values() for p in ps),
        "places": tuple(p for ps in PLACE_PHRASES[phrasing].values() for p in ps),
        "ordinals": tuple(p for ps in ORDINAL_PHRASES[phrasing].values() for p in ps),
        "bay_fillers": BAY_FILLERS[phrasing],
    }
    return out


def template_pattern(template: str) -> re.Pattern:
    """A regex matching every sentence a template can produce (slots are
    wildcards): tells whether a text was made by that template."""
    parts = re.split(r"(\{[A-Za-z]+\})", template)
    rx = "".join(".+?" if re.fullmatch(r"\{[A-Za-z]+\}", p) else re.escape(p) for p in parts)
    return re.compile(rf"^{rx}$", re.IGNORECASE)


def _check_phrasing(phrasing: str) -> None:
    if phrasing not in PHRASINGS:
        raise InputError(f"unknown phrasing {phrasing!r}; allowed: {', '.join(PHRASINGS)}")


def _article(det: str, next_word: str) -> str:
    if det == "a" and next_word[:1].lower() in "aeiou":
        return "an"
    return det


def describe(descriptor: Descriptor, rng: np.random.Generator, phrasing: str = "base",
             determiner: str | None = None) -> str:
    """The noun phrase of a descriptor: "the second parked red car on the right"."""
    _check_phrasing(phrasing)
    d = descriptor
    noun = pick(rng, CATEGORY_PHRASES[phrasing][d.category])
    person = d.category in PEOPLE
    core = noun
    if d.color is not None:
        cword = pick(rng, COLOR_WORDS[phrasing][d.color])
        pattern = pick(rng, COLOR_PATTERNS[phrasing]["person" if person else "object"])
        core = pattern.format(c=cword, n=noun)
    pre: list[str] = []
    post: list[str] = []
    if d.place is not None:
        phrase = pick(rng, PLACE_PHRASES[phrasing][d.place])
        (pre if d.place in PRE_PLACES else post).append(phrase)
    if d.side is not None:
        post.append(pick(rng, SIDE_PHRASES[phrasing][d.side]))
    if d.ordinal is not None:
        pre.insert(0, pick(rng, ORDINAL_PHRASES[phrasing][d.ordinal]))
        det = "the"
    elif determiner is not None:
        det = determiner
    else:
        u = float(rng.random())
        acc = 0.0
        det = DETERMINERS[-1][0]
        for word, p in DETERMINERS:
            acc += p
            if u < acc:
                det = word
                break
    words = pre + [core] + post
    phrase = " ".join(words)
    if det:
        phrase = f"{_article(det, phrase)} {phrase}"
    return phrase


@dataclass(frozen=True)
class RenderedInstruction:
    text: str
    template: str        # e.g. "base/3"
    phrasing: str
    verb: str
    relation_phrase: str


def compose_instruction(verb: str | None, relation: str, descriptor: Descriptor, rng: np.random.Generator,
                        phrasing: str = "base", family: str | None = None) -> RenderedInstruction:
    """Instruction text plus which template and phrases made it."""
    _check_phrasing(phrasing)
    if relation not in RELATIONS:
        raise InputError(f"unknown relation {relation!r}; allowed: {', '.join(RELATIONS)}")
    if verb is None:
        verb = pick(rng, VERBS[phrasing])
    ti = int(rng.integers(len(TEMPLATES[phrasing])))
    template = TEMPLATES[phrasing][ti]
    rel = pick(rng, RELATION_PHRASES[phrasing][relation])
    if family == "parking" and relation in BAY_RELATIONS and float(rng.random()) < 0.5:
        rel = f"{pick(rng, BAY_FILLERS[phrasing])} {rel}"
    lm = describe(descriptor, rng, phrasing)
    text = template.format(verb=verb, Verb=verb[:1].upper() + verb[1:], rel=rel,
                           Rel=rel[:1].upper() + rel[1:], lm=lm)
    text = text[:1].upper() + text[1:]
    return RenderedInstruction(text, f"{phrasing}/{ti}", phrasing, verb, rel)


def render_instruction(verb: str | None, relation: str, descriptor: Descriptor, rng: np.random.Generator,
                       phrasing: str = "base", family: str | None = None) -> str:
    """One instruction sentence. `verb` None draws one from the phrasing set."""
    return compose_instruction(verb, relation, descriptor, rng, phrasing, family).text


# ---------------------------------------------------------------------------
# Resolver
# ---------------------------------------------------------------------------

def _phrase_table(kind: dict[str, dict]) -> list[tuple[str, object]]:
    """(phrase, value) over both phrasing sets, longest phrase first."""
    table = {}
    for per_set in kind.values():
        for value, phrases in per_set.items():
            for p in phrases:
                prev = table.setdefault(p.lower(), value)
                if prev != value:
                    raise AssertionError(f"phrase {p!r} means both {prev!r} and {value!r}")
    return [(p, v, _pattern(p)) for p, v in sorted(table.items(), key=lambda kv: (-len(kv[0]), kv[0]))]


class _Tables:
    _built = None

    @classmethod
    def get(cls):
        if cls._built is None:
            cls._built = {
                "relation": _phrase_table(RELATION_PHRASES),
                "category": _phrase_table(CATEGORY_PHRASES),
                "color": _phrase_table(COLOR_WORDS),
                "side": _phrase_table(SIDE_PHRASES),
                "place": _phrase_table(PLACE_PHRASES),
                "ordinal": _phrase_table(ORDINAL_PHRASES),
                "filler": [(p, "filler", _pattern(p)) for p in sorted(
                    {p for ps in list(VERBS.values()) + list(BAY_FILLERS.values()) for p in ps},
                    key=lambda p: (-len(p), p))],
            }
        return cls._built


def _normalise(text: str) -> str:
    t = text.lower().replace("\u2019", "'")
    t = re.sub(r"[^a-z0-9'\- ]+", " ", t)
    t = re.sub(r"(?<![a-z0-9])-|-(?![a-z0-9])", " ", t)   # keep only word-internal hyphens
    return " " + re.sub(r"\s+", " ", t).strip() + " "


def _pattern(phrase: str) -> re.Pattern:
    # word boundaries; a hyphen counts as one ("red-coloured" names red)
    return re.compile(r"(?<![a-z0-9'])" + re.escape(phrase) + r"(?![a-z0-9'])")


def _take(text: str, table, kind: str, required: bool):
    """Find the phrases of one kind (longest first) and blank them out; return
    (value or None, text). Two different values is an error."""
    found = []
    for phrase, value, pat in table:
        while True:
            m = pat.search(text)
            if m is None:
                break
            found.append(value)
            text = text[:m.start()] + " | " + text[m.end():]
    values = list(dict.fromkeys(found))
    if len(values) > 1:
        raise ValueError(f"instruction names several {kind}s: {', '.join(map(str, values))}")
    if required and not values:
        raise ValueError(f"instruction names no {kind}")
    return (values[0] if values else None), text


def parse_instruction(text: str) -> tuple[str, Descriptor]:
    """(relation, descriptor) of an instruction of either phrasing set.
    Raises ValueError for text that names no (or several) relations/categories."""
    tables = _Tables.get()
    t = _normalise(text)
    _, t = _take(t, tables["filler"], "filler", required=False)   # verbs may say "the car"
    relation, t = _take(t, tables["relation"], "relation", required=True)
    category, t = _take(t, tables["category"], "category", required=True)
    side, t = _take(t, tables["side"], "side", required=False)
    place, t = _take(t, tables["place"], "place", required=False)
    ordinal, t = _take(t, tables["ordinal"], "ordinal", required=False)
    color, t = _take(t, tables["color"], "color", required=False)
    return relation, Descriptor(category, color, side, place, ordinal)


# ---------------------------------------------------------------------------
# Matching against a landmark table
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class LandmarkFacts:
    """What the resolver needs of a landmark."""

    id: str
    category: str
    color: str | None
    side: str
    place: str      # descriptor place
    x: float        # position along the road (the ego drives toward +x)


def landmark_facts(lm) -> LandmarkFacts:
    """From a LandmarkSpec, PlacedLandmark, LandmarkView or an annotation row (dict)."""
    if isinstance(lm, dict):
        get = lm.get
    else:
        def get(name, default=None):
            return getattr(lm, name, default)
    spot = get("spot")
    side = get("side")
    if side is None and spot is not None:
        side = "right" if int(spot[0]) == 1 else "left"
    place = get("place")
    if place is None and spot is not None:
        place = "bay"
    x = get("x")
    if x is None:
        box = get("box3d")
        if box is not None:
            x = box["center"][0]
        elif get("s_m") is not None:
            x = get("s_m")
        elif spot is not None:
            x = bay_center_x(int(spot[1]))   # a spot is a parking bay
        else:
            x = 0.0
    cat = get("category")
    return LandmarkFacts(str(get("id")), cat, get("color"), side, landmark_place(cat, place), float(x))


def _matches_base(f: LandmarkFacts, d: Descriptor) -> bool:
    return (f.category == d.category
            and (d.color is None or f.color == d.color)
            and (d.side is None or f.side == d.side)
            and (d.place is None or f.place == d.place))


def matching_landmarks(descriptor: Descriptor, landmarks) -> list[str]:
    """Ids of the landmarks the descriptor refers to, in table order; with an
    ordinal, the k-th nearest (smallest x) of the others' matches, or none."""
    facts = [lm if isinstance(lm, LandmarkFacts) else landmark_facts(lm) for lm in landmarks]
    hits = [f for f in facts if _matches_base(f, descriptor)]
    if descriptor.ordinal is None:
        return [f.id for f in hits]
    ordered = sorted(hits, key=lambda f: (f.x, f.id))
    k = descriptor.ordinal - 1
    return [ordered[k].id] if k < len(ordered) else []


def attribute_differences(descriptor: Descriptor, fact: LandmarkFacts) -> list[str]:
    """The specified (non-ordinal) attributes in which a landmark differs from the descriptor."""
    out = []
    if fact.category != descriptor.category:
        out.append("category")
    for name in ("color", "side", "place"):
        want = getattr(descriptor, name)
        if want is not None and getattr(fact, name) != want:
            out.append(name)
    return out
