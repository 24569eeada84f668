"""Instruction perturbations, five severities each, deterministic per seed:
typos (keyboard-adjacent substitutions, swaps, drops), casing and
punctuation, filler words and hesitations, speech-recognition homophones."""
from __future__ import annotations

import re

import numpy as np

# QWERTY neighbours of each letter
_ROWS = ("qwertyuiop", "asdfghjkl", "zxcvbnm")
ADJACENT: dict[str, str] = {}
for _r, _row in enumerate(_ROWS):
    for _i, _ch in enumerate(_row):
        near = [_row[j] for j in (_i - 1, _i + 1) if 0 <= j < len(_row)]
        for _dr in (-1, 1):
            if 0 <= _r + _dr < len(_ROWS):
                other = _ROWS[_r + _dr]
                near += [other[j] for j in (_i - 1, _i, _i + 1) if 0 <= j < len(other)]
        ADJACENT[_ch] = "".join(near)

TYPO_RATE = (0.04, 0.08, 0.12, 0.18, 0.25)          # share of the letters hit
CASE_RATE = (0.15, 0.3, 0.5, 0.75, 1.0)             # share of the words re-cased / marks changed
FILLER_COUNT = (1, 2, 3, 4, 6)
HOMOPHONE_RATE = (0.2, 0.4, 0.6, 0.8, 1.0)          # share of the replaceable words replaced

FILLERS = ("um", "uh", "er", "like", "you know", "so", "hmm", "I mean", "well", "okay so", "uh, wait,", "sort of")
# what a speech recogniser may write for a word of the instruction vocabulary
HOMOPHONES: dict[str, tuple[str, ...]] = {
    "right": ("write", "rite"), "red": ("read",), "blue": ("blew",), "two": ("to", "too"), "to": ("two", "too"),
    "for": ("four",), "four": ("for",), "one": ("won",), "by": ("buy", "bye"), "behind": ("be hind",),
    "white": ("wight",), "wait": ("weight",), "stop": ("stopped",), "park": ("bark",), "car": ("card",),
    "van": ("fan",), "bus": ("buzz",), "cone": ("cone", "cohn"), "pull": ("pool",), "there": ("their",),
    "next": ("nex",), "the": ("a",), "a": ("the",), "in": ("inn",), "side": ("sighed",), "left": ("lift",),
    "truck": ("track",), "green": ("grin",), "black": ("block",), "yellow": ("hello",), "silver": ("sliver",),
    "place": ("plays",), "spot": ("spit",), "front": ("fronts",), "off": ("of",), "of": ("off",),
    "cyclist": ("psychlist",), "pedestrian": ("pedestrians",), "me": ("mi",), "ahead": ("a head",),
}
_WORD = re.compile(r"[A-Za-z]+")


def _typos(text: str, severity: int, rng: np.random.Generator) -> str:
    chars = list(text)
    letters = [i for i, c in enumerate(chars) if c.isalpha()]
    n = max(1, int(round(TYPO_RATE[severity - 1] * len(letters))))
    for i in sorted(rng.choice(letters, size=min(n, len(letters)), replace=False)) if letters else []:
        c = chars[i]
        kind = rng.integers(3)
        if kind == 0 and c.lower() in ADJACENT:                     # a neighbouring key
            sub = ADJACENT[c.lower()][rng.integers(len(ADJACENT[c.lower()]))]
            chars[i] = sub.upper() if c.isupper() else sub
        elif kind == 1 and i + 1 < len(chars) and chars[i + 1].isalpha():   # two letters swapped
            chars[i], chars[i + 1] = chars[i + 1], chars[i]
        else:                                                        # a dropped letter
            chars[i] = ""
    return "".join(chars)


def _casing(text: str, severity: int, rng: np.random.Generator) -> str:
    rate = CASE_RATE[severity - 1]
    out = []
    for tok in re.split(r"(\s+)", text):
        if tok.strip() and rng.random() < rate:
            mode = rng.integers(3)
            tok = tok.upper() if mode == 0 else tok.lower() if mode == 1 else tok.capitalize()
        out.append(tok)
    s = "".join(out)
    if rng.random() < rate:
        s = s.rstrip(".!?")                                           # no final mark ...
    if severity >= 3 and rng.random() < rate:
        s = s.replace(",", "")                                        # ... no commas ...
    if severity >= 4:
        s = s + ("!!" if rng.random() < 0.5 else " ...")              # ... or stray ones
    return s


def _fillers(text: str, severity: int, rng: np.random.Generator) -> str:
    words = text.split(" ")
    for _ in range(FILLER_COUNT[severity - 1]):
        pos = int(rng.integers(len(words) + 1))
        f = FILLERS[rng.integers(len(FILLERS))]
        words.insert(pos, f + ("," if rng.random() < 0.5 else ""))
    if severity >= 3:                                                  # a hesitation: a word said twice
        i = int(rng.integers(len(words)))
        words.insert(i, words[i].rstrip(".,") + "...")
    return " ".join(words)


def _homophones(text: str, severity: int, rng: np.random.Generator) -> str:
    rate = HOMOPHONE_RATE[severity - 1]

    def sub(m: re.Match) -> str:
        w = m.group(0)
        alts = HOMOPHONES.get(w.lower())
        if not alts or rng.random() >= rate:
            return w
        alt = alts[rng.integers(len(alts))]
        return alt.capitalize() if w[0].isupper() else alt
    return _WORD.sub(sub, text)


PERTURBATIONS = {"typos": _typos, "casing": _casing, "fillers": _fillers, "homophones": _homophones}


def perturb_instruction(text: str, name: str, severity: int, seed: int) -> str:
    """`text` under perturbation `name` at `severity` (the same seed, the same text)."""
    if not text:
        return text
    return PERTURBATIONS[name](text, int(severity), np.random.default_rng(seed))


def char_edit_rate(a: str, b: str) -> float:
    """Levenshtein distance over the longer length (for tests and tables)."""
    if a == b:
        return 0.0
    prev = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        cur = [i]
        for j, cb in enumerate(b, 1):
            cur.append(min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (ca != cb)))
        prev = cur
    return prev[-1] / max(len(a), len(b))
