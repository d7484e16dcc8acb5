"""The command grammar: sentences to moves of the mixing coefficients."""

from __future__ import annotations

import math

import pytest

from learning.errors import PbdlabError
from learning.motion_words import (
    DEFAULT_STEP,
    GRAMMAR,
    Command,
    CommandError,
    apply,
    parse,
)


def test_thesis_sentence_means_higher_by_the_default_step():
    command = parse("not high enough, go higher to grasp")
    assert command.target == "high"
    assert command.step == DEFAULT_STEP == 0.25
    assert command.words == ("not high enough", "go", "higher", "to", "grasp")


def test_not_enough_alone_gives_the_comparative_direction():
    assert parse("not big enough").target == "big"


@pytest.mark.parametrize(("text", "target", "step"), [
    ("a bit bigger", "big", 0.1),
    ("slightly wider please", "big", 0.1),
    ("a little smaller", "small", 0.1),
    ("much lower", "low", 0.5),
    ("move it a lot higher.", "high", 0.5),
    ("far narrower", "small", 0.5),
    ("Lower", "low", 0.25),
])
def test_magnitudes_and_directions(text, target, step):
    command = parse(text)
    assert (command.target, command.step) == (target, step)


def test_unknown_word_is_named_and_the_grammar_listed():
    with pytest.raises(CommandError) as err:
        parse("go higher quickly")
    msg = str(err.value)
    assert '"quickly"' in msg and "higher" in msg and "a bit" in msg
    assert isinstance(err.value, PbdlabError) and isinstance(err.value, ValueError)


def test_a_lone_article_is_not_a_magnitude():
    with pytest.raises(CommandError, match='"a"'):
        parse("a higher")


@pytest.mark.parametrize(("text", "words"), [
    ("higher lower", ("high", "low")),
    ("not high enough, go lower", ("high", "low")),
])
def test_contradictory_directions_raise_naming_both(text, words):
    with pytest.raises(CommandError, match="contradictory directions") as err:
        parse(text)
    assert all(w in str(err.value) for w in words)


def test_contradictory_magnitudes_raise():
    with pytest.raises(CommandError, match="0.1 and 0.5"):
        parse("a bit much higher")


def test_repeated_direction_is_one_command():
    assert parse("higher, higher").target == "high"


def test_sentence_without_direction_raises():
    with pytest.raises(CommandError, match="no direction"):
        parse("go to the box")


def test_custom_vocabulary_maps_words_to_primitives():
    words = {"taller": "tall", "shorter": "short"}
    assert parse("not tall enough, go taller", words).target == "tall"
    with pytest.raises(CommandError, match='"higher"'):
        parse("higher", words)


def test_apply_moves_towards_the_target_and_keeps_the_sum():
    c = {"small": 0.7, "big": 0.3}
    out = apply(parse("a bit bigger"), c)
    assert math.isclose(sum(out.values()), 1.0)
    assert out["big"] == pytest.approx(0.9 * 0.3 + 0.1)
    assert out["small"] == pytest.approx(0.9 * 0.7)
    assert out["big"] > c["big"]
    # Repeated commands converge on the labelled proto-symbol.
    for _ in range(60):
        out = apply(parse("much bigger"), out)
    assert out["big"] == pytest.approx(1.0)


def test_apply_to_a_primitive_the_model_lacks_names_the_known_ones():
    with pytest.raises(CommandError, match="known primitives: low, high"):
        apply(parse("bigger"), {"low": 0.5, "high": 0.5})


def test_apply_rejects_coefficients_not_summing_to_one():
    with pytest.raises(CommandError, match="sum of 1, found 0.9"):
        apply(Command("high", 0.25, ("higher",)), {"low": 0.4, "high": 0.5})


def test_grammar_text_describes_the_vocabulary():
    for word in ("bigger", "narrower", "higher", "lower", "not X enough", "a lot", "please"):
        assert word in GRAMMAR
