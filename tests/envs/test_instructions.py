import re

import numpy as np
import pytest

from envs.instructions import (PHRASINGS, TEMPLATES, Descriptor, LandmarkFacts, compose_instruction,
                               landmark_place, matching_landmarks, parse_instruction, phrasing_vocabulary,
                               render_instruction, template_pattern)
from envs.spec import LandmarkSpec
from envs.vocab import CATEGORIES, COLORS, RELATIONS, SIDES

PLACES_BY_CATEGORY = {"car": ("parked",), "truck": ("parked",), "bus": ("parked",), "van": ("parked",),
                      "pedestrian": ("sidewalk", "curb", "road", "bay"), "cyclist": ("curb", "sidewalk", "road"),
                      "cone": ("road", "curb", "bay")}


def random_descriptor(rng) -> Descriptor:
    cat = CATEGORIES[int(rng.integers(len(CATEGORIES)))]
    color = COLORS[int(rng.integers(len(COLORS)))] if rng.random() < 0.7 else None
    side = SIDES[int(rng.integers(2))] if rng.random() < 0.6 else None
    places = PLACES_BY_CATEGORY[cat]
    place = places[int(rng.integers(len(places)))] if rng.random() < 0.3 else None
    ordinal = int(rng.integers(1, 4)) if rng.random() < 0.2 else None
    return Descriptor(cat, color, side, place, ordinal)


def word_in(phrase: str, text: str) -> bool:
    return re.search(r"(?<![a-z0-9'])" + re.escape(phrase.lower()) + r"(?![a-z0-9'])", text.lower()) is not None


@pytest.mark.parametrize("phrasing", PHRASINGS)
def test_render_parse_round_trip(phrasing):
    rng = np.random.default_rng(1)
    for _ in range(600):
        d = random_descriptor(rng)
        rel = RELATIONS[int(rng.integers(len(RELATIONS)))]
        family = "parking" if rng.random() < 0.4 else "curbside"
        text = render_instruction(None, rel, d, rng, phrasing, family)
        assert parse_instruction(text) == (rel, d), text


def test_every_verb_relation_and_template_is_used_and_parses():
    rng = np.random.default_rng(2)
    d = Descriptor("car", "red", "right")
    for phrasing in PHRASINGS:
        vocab = phrasing_vocabulary(phrasing)
        templates, verbs = set(), set()
        for _ in range(400):
            for rel in RELATIONS:
                ins = compose_instruction(None, rel, d, rng, phrasing, "parking")
                assert parse_instruction(ins.text) == (rel, d)
                templates.add(ins.template)
                verbs.add(ins.verb)
        assert len(templates) == len(TEMPLATES[phrasing])
        assert verbs == set(vocab["verbs"])


def test_parse_examples_from_the_paper_and_design():
    assert parse_instruction("Pull up right next to pedestrian on the left") == (
        "next_to", Descriptor("pedestrian", side="left"))
    assert parse_instruction("Park behind the red car on the right.") == ("behind", Descriptor("car", "red", "right"))
    assert parse_instruction("Park in the spot to the left of the white car.") == (
        "left_of", Descriptor("car", "white"))
    assert parse_instruction("Stop the car right behind the second parked silver car on the right.") == (
        "behind", Descriptor("car", "silver", "right", "parked", 2))
    # paraphrase phrasing, landmark before the verb
    assert parse_instruction("See the 2nd grey-coloured minivan on your left? Halt just past it.") == (
        "in_front_of", Descriptor("van", "silver", "left", None, 2))


@pytest.mark.parametrize("text", ["Park the car.", "Stop behind it.", "Stop behind the car next to the bus.",
                                  "Park next to the car and the truck."])
def test_parse_rejects_missing_or_ambiguous(text):
    with pytest.raises(ValueError):
        parse_instruction(text)


def test_descriptor_validates():
    with pytest.raises(ValueError):
        Descriptor("tank")
    with pytest.raises(ValueError):
        Descriptor("car", color="pink")
    with pytest.raises(ValueError):
        Descriptor("car", ordinal=4)


def test_matching_landmarks_attributes_places_and_ordinals():
    table = [
        LandmarkSpec(id="a", category="car", color="red", side="right", s_m=30),
        LandmarkSpec(id="b", category="car", color="red", side="right", s_m=15),
        LandmarkSpec(id="c", category="car", color="blue", side="left", s_m=20),
        LandmarkSpec(id="d", category="pedestrian", color="red", side="left", s_m=25, place="curb"),
        LandmarkSpec(id="e", category="pedestrian", color="red", side="left", s_m=40),   # sidewalk (default)
    ]
    assert matching_landmarks(Descriptor("car", "red"), table) == ["a", "b"]
    assert matching_landmarks(Descriptor("car", side="left"), table) == ["c"]
    assert matching_landmarks(Descriptor("car", "red", ordinal=1), table) == ["b"]      # nearest first
    assert matching_landmarks(Descriptor("car", "red", ordinal=2), table) == ["a"]
    assert matching_landmarks(Descriptor("car", "red", ordinal=3), table) == []
    assert matching_landmarks(Descriptor("pedestrian", place="curb"), table) == ["d"]
    assert matching_landmarks(Descriptor("pedestrian", place="sidewalk"), table) == ["e"]
    assert matching_landmarks(Descriptor("car", place="parked"), table) == ["a", "b", "c"]
    assert matching_landmarks(Descriptor("bus"), table) == []
    # parking: spot row gives the side, bays the place
    park = [LandmarkSpec(id="p", category="car", color="white", spot=(1, 4)),
            LandmarkSpec(id="q", category="cone", color="white", spot=(0, 2))]
    assert matching_landmarks(Descriptor("car", side="right"), park) == ["p"]
    assert matching_landmarks(Descriptor("cone", place="bay", side="left"), park) == ["q"]
    # annotation rows (dicts) work too
    rows = [{"id": "x", "category": "van", "color": "green", "side": "left", "place": "lane", "x": 12.0}]
    assert matching_landmarks(Descriptor("van", "green", "left", "parked"), rows) == ["x"]


def test_landmark_place_mapping():
    assert landmark_place("car", "lane") == "parked"
    assert landmark_place("truck", "bay") == "parked"
    assert landmark_place("pedestrian", "lane") == "road"
    assert landmark_place("cone", None) == "road"
    assert landmark_place("pedestrian", None) == "sidewalk"
    assert landmark_place("cone", "bay") == "bay"


def test_paraphrase_phrases_never_appear_in_base_text():
    """Every verb, relation, category, colour, side, place, ordinal and filler
    phrase of the paraphrase set is absent from base instructions, and so is
    the literal text of every paraphrase template."""
    rng = np.random.default_rng(3)
    base_texts = [render_instruction(None, RELATIONS[i % 5], random_descriptor(rng), rng, "base",
                                     "parking" if i % 3 == 0 else "curbside") for i in range(1500)]
    para = phrasing_vocabulary("paraphrase")
    base = phrasing_vocabulary("base")
    for kind, phrases in para.items():
        own = [p for p in phrases if p not in base[kind]] if kind == "colors" else phrases
        if kind != "colors":
            assert not set(phrases) & set(base[kind]), kind
        for p in own:
            assert not any(word_in(p, t) for t in base_texts), (kind, p)
    for template in TEMPLATES["paraphrase"]:
        pat = template_pattern(template)
        assert not any(pat.match(t) for t in base_texts), template
    assert not set(TEMPLATES["paraphrase"]) & set(TEMPLATES["base"])


def test_template_patterns_recognise_their_own_sentences():
    rng = np.random.default_rng(4)
    for phrasing in PHRASINGS:
        for _ in range(200):
            ins = compose_instruction(None, "behind", random_descriptor(rng), rng, phrasing, "curbside")
            template = TEMPLATES[phrasing][int(ins.template.split("/")[1])]
            assert template_pattern(template).match(ins.text), (template, ins.text)


def test_facts_from_placed_landmarks_and_views_agree_with_specs():
    from envs.families import curbside
    from envs.instructions import landmark_facts
    spec = LandmarkSpec(id="a", category="cyclist", color="blue", side="left", s_m=22.0, place="lane")
    f1 = landmark_facts(spec)
    f2 = landmark_facts(curbside.place_landmark(0, spec, ""))
    assert (f1.category, f1.color, f1.side, f1.place) == (f2.category, f2.color, f2.side, f2.place) == (
        "cyclist", "blue", "left", "road")
    assert isinstance(f2, LandmarkFacts) and abs(f1.x - f2.x) < 1e-9


def _words(texts) -> set[str]:
    return {w for t in texts for w in re.findall(r"[a-z0-9']+", t.lower())}


def test_augment_set_shares_no_word_with_the_held_out_paraphrase_set():
    """Training-time augmentation must not leak the test-paraphrase wording:
    no word of an augment phrase or template is a paraphrase-only word."""
    def all_words(phrasing):
        v = phrasing_vocabulary(phrasing)
        frags = [re.sub(r"\{[A-Za-z]+\}", " ", t) for t in TEMPLATES[phrasing]]
        return _words([p for ps in v.values() for p in ps] + frags)
    function_words = {"a", "an", "the", "at", "it", "with", "to", "of", "in", "on", "for", "and", "you"}
    held_out = all_words("paraphrase") - all_words("base") - function_words
    assert {"before", "beyond", "lorry", "pylon", "grey", "kerb"} <= held_out   # the check has teeth
    leaked = all_words("augment") & held_out
    assert not leaked, sorted(leaked)
    # and generated augment sentences contain none of them either
    rng = np.random.default_rng(5)
    texts = [render_instruction(None, RELATIONS[i % 5], random_descriptor(rng), rng, "augment",
                                "parking" if i % 2 else "curbside") for i in range(1000)]
    assert not _words(texts) & held_out
