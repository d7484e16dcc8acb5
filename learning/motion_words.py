"""Commands in words: a sentence moves the mixing coefficients of the mimesis model (thesis
§5.1's "not high enough, go higher to grasp").

A command names a direction, towards one labelled primitive, and optionally a magnitude. The
coefficients c (primitive name → c, summing to 1) move towards the target k by a step α:
c' = (1 − α) c + α e_k, which keeps the sum at 1 and stays on the simplex when c is on it
(a convex step towards the proto-symbol labelled k). Parsing is strict: a word the grammar
does not know is an error that names it, so a misheard command is never half-obeyed.

Example
-------
>>> command = parse("not high enough, go higher to grasp")
>>> command.target, command.step
('high', 0.25)
>>> apply(command, {"low": 0.5, "high": 0.5})
{'low': 0.375, 'high': 0.625}
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

from learning.errors import ParameterError

__all__ = [
    "DEFAULT_STEP",
    "DEFAULT_WORDS",
    "FILLERS",
    "GRAMMAR",
    "MAGNITUDES",
    "Command",
    "CommandError",
    "apply",
    "describe",
    "parse",
]


class CommandError(ParameterError):
    """A sentence the grammar does not understand, or a command the model cannot obey."""


#: Direction word → target primitive name, for primitives named small, big, low and high.
DEFAULT_WORDS: Mapping[str, str] = MappingProxyType({
    "bigger": "big", "larger": "big", "wider": "big",
    "smaller": "small", "narrower": "small",
    "higher": "high",
    "lower": "low",
})

#: Magnitude phrase → step α; without one the step is :data:`DEFAULT_STEP`.
MAGNITUDES: Mapping[str, float] = MappingProxyType({
    "a bit": 0.1, "slightly": 0.1, "a little": 0.1,
    "much": 0.5, "a lot": 0.5, "far": 0.5,
})
DEFAULT_STEP = 0.25

#: Words that carry no meaning in a command.
FILLERS: frozenset[str] = frozenset(
    {"go", "move", "to", "grasp", "the", "box", "it", "please"})

_SUM_TOL = 1e-6
_PUNCTUATION = re.compile(r"[,.;!]")


@dataclass(frozen=True)
class Command:
    """A parsed sentence: move towards primitive ``target`` by step ``step`` (0 < α ≤ 1).

    ``words`` are the understood words and phrases in order (fillers included), e.g.
    ``("not high enough", "go", "higher", "to", "grasp")``.
    """

    target: str
    step: float
    words: tuple[str, ...]


def describe(words: Mapping[str, str] = DEFAULT_WORDS) -> str:
    """The grammar as text, for help texts and error messages."""
    by_target: dict[str, list[str]] = {}
    for word, target in words.items():
        by_target.setdefault(target, []).append(word)
    directions = "; ".join(f"{', '.join(ws)} → {t}" for t, ws in sorted(by_target.items()))
    steps: dict[float, list[str]] = {}
    for phrase, step in MAGNITUDES.items():
        steps.setdefault(step, []).append(f'"{phrase}"')
    magnitudes = "; ".join(f"{', '.join(ps)} → {s:g}" for s, ps in sorted(steps.items()))
    attrs = "/".join(sorted(by_target))
    return (
        "A command is one direction, optionally one magnitude, and filler words, in any "
        "order.\n"
        f"  direction: {directions}; or \"not X enough\" with X one of {attrs}, meaning "
        "the same as X's comparative\n"
        f"  magnitude: {magnitudes}; none → {DEFAULT_STEP:g}\n"
        f"  fillers: {', '.join(sorted(FILLERS))}; punctuation , . ; ! is ignored\n"
        "Repeating a direction is allowed; two different directions or magnitudes are "
        "an error. The coefficients move as c' = (1 − step)·c + step·e_target.\n"
        'Example: "not high enough, go higher to grasp" → towards high by 0.25.'
    )


GRAMMAR = describe(DEFAULT_WORDS)


def _check_words(words: Mapping[str, str]) -> None:
    reserved = FILLERS | {"not", "enough"} | {w for p in MAGNITUDES for w in p.split()}
    for word, target in words.items():
        if not re.fullmatch(r"[a-z]+", word) or not isinstance(target, str) or not target:
            raise CommandError(f"words: expected lower-case single words mapped to primitive "
                               f"names, found {word!r} → {target!r}")
        if word in reserved:
            raise CommandError(f"words: {word!r} is already a filler or magnitude word")


def parse(text: str, words: Mapping[str, str] = DEFAULT_WORDS) -> Command:
    """Parse one sentence (see :data:`GRAMMAR`) into a :class:`Command`.

    ``words`` maps direction words to primitive names; "not X enough" accepts as X any of
    those primitive names. A :class:`CommandError` names unknown words, or the conflicting
    directions or magnitudes.
    """
    if not isinstance(text, str):
        raise CommandError(f"expected a sentence, found {type(text).__name__}")
    _check_words(words)
    attributes = set(words.values())
    tokens = _PUNCTUATION.sub(" ", text.lower()).split()
    understood: list[str] = []
    targets: list[str] = []
    steps: list[float] = []
    unknown: list[str] = []
    i = 0
    while i < len(tokens):
        tok = tokens[i]
        pair = " ".join(tokens[i:i + 2])
        if tok == "not" and i + 2 < len(tokens) and tokens[i + 1] in attributes \
                and tokens[i + 2] == "enough":
            # "not high enough": the lack names the direction, as "higher" does.
            targets.append(tokens[i + 1])
            understood.append(" ".join(tokens[i:i + 3]))
            i += 3
        elif pair in MAGNITUDES:
            steps.append(MAGNITUDES[pair])
            understood.append(pair)
            i += 2
        elif tok in MAGNITUDES:
            steps.append(MAGNITUDES[tok])
            understood.append(tok)
            i += 1
        else:
            if tok in words:
                targets.append(words[tok])
            elif tok not in FILLERS:
                unknown.append(tok)
                i += 1
                continue
            understood.append(tok)
            i += 1
    if unknown:
        listed = ", ".join(f'"{u}"' for u in dict.fromkeys(unknown))
        raise CommandError(f"unknown word(s) {listed} in {text!r}. {describe(words)}")
    if len(set(targets)) > 1:
        raise CommandError(f"contradictory directions in {text!r}: towards "
                           f"{' and '.join(dict.fromkeys(targets))}")
    if not targets:
        raise CommandError(f"no direction in {text!r}: expected one of "
                           f"{', '.join(words)} or \"not X enough\"")
    if len(set(steps)) > 1:
        raise CommandError(f"contradictory magnitudes in {text!r}: "
                           f"{' and '.join(f'{s:g}' for s in dict.fromkeys(steps))}")
    step = steps[0] if steps else DEFAULT_STEP
    return Command(targets[0], step, tuple(understood))


def apply(command: Command, coefficients: Mapping[str, float]) -> dict[str, float]:
    """New coefficients c' = (1 − α) c + α e_k (primitive name → c, summing to 1).

    ``coefficients`` must sum to 1 (±1e-6) and name the command's target, else a
    :class:`CommandError` names the sum or the known primitives. Negative (extrapolating)
    coefficients are allowed and shrink by (1 − α).
    """
    if not coefficients:
        raise CommandError("coefficients: expected at least one primitive, found none")
    values = {str(k): float(v) for k, v in coefficients.items()}
    if not all(math.isfinite(v) for v in values.values()):
        raise CommandError(f"coefficients: expected finite numbers, found {values}")
    total = math.fsum(values.values())
    if abs(total - 1.0) > _SUM_TOL:
        raise CommandError(f"coefficients: expected a sum of 1, found {total:.9g}")
    if command.target not in values:
        raise CommandError(f"the model has no primitive {command.target!r}; known primitives: "
                           f"{', '.join(values)}")
    alpha = command.step
    if not 0.0 < alpha <= 1.0:
        raise CommandError(f"step: expected 0 < step ≤ 1, found {alpha}")
    return {k: (1.0 - alpha) * v + (alpha if k == command.target else 0.0)
            for k, v in values.items()}
