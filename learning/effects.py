"""Motion effects against mixing coefficients (thesis §5.2.5, Figs. 5-6 and 5-9).

Between two primitives a and b the mixture is (c, 1 − c); the robot measures the effect of
each mixture (the size or the height of the box it lifts). A first-order regression
effect = intercept + slope · c relates the two, and for a wanted effect the coefficient is
read back from it (Tables 5.2 and 5.4).
"""

from __future__ import annotations

import csv
import io
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from learning.errors import ParameterError

__all__ = ["EffectTable", "EffectsError", "ExtrapolationWarning", "LinearEffect",
           "parse_effects_csv"]


class EffectsError(ParameterError):
    """An effects table or a target that cannot be used."""


class ExtrapolationWarning(UserWarning):
    """A coefficient outside [0, 1]: the motion is not between the demonstrations."""


@dataclass(frozen=True)
class EffectTable:
    """Measured effects: ``names`` (a, b), coefficients of a (n,), effects (n,); NaN where
    no box was lifted."""

    names: tuple[str, str]
    coefficient_a: np.ndarray
    effect: np.ndarray

    def to_csv(self) -> str:
        """CSV with columns a, b, effect (an empty effect where nothing was lifted)."""
        out = io.StringIO()
        w = csv.writer(out, lineterminator="\n")
        w.writerow([*self.names, "effect"])
        for c, e in zip(self.coefficient_a, self.effect, strict=True):
            w.writerow([f"{c:g}", f"{1.0 - c:g}", "" if math.isnan(e) else f"{e:.2f}"])
        return out.getvalue()


def parse_effects_csv(text: str, where: str = "effects") -> EffectTable:
    """Read a table written by :meth:`EffectTable.to_csv` (or by hand): a header naming the
    two primitives then ``effect``, one row per mixture; each row's coefficients sum to 1."""
    rows = [r for r in csv.reader(io.StringIO(text)) if any(c.strip() for c in r)]
    if not rows:
        raise EffectsError(f"{where}: empty; expected a header 'a,b,effect' and rows")
    head = [c.strip() for c in rows[0]]
    if len(head) != 3 or head[2] != "effect" or not head[0] or not head[1] or head[0] == head[1]:
        raise EffectsError(f"{where}: header {','.join(head)!r}; expected two primitive names "
                           f"then 'effect', e.g. 'small,big,effect'")
    coeff, effect = [], []
    for i, r in enumerate(rows[1:], start=2):
        if len(r) != 3:
            raise EffectsError(f"{where}, line {i}: expected 3 columns, found {len(r)}")
        try:
            a, b = float(r[0]), float(r[1])
            e = float(r[2]) if r[2].strip() else math.nan
        except ValueError:
            raise EffectsError(f"{where}, line {i}: {','.join(r)!r} is not numbers") from None
        if not (math.isfinite(a) and math.isfinite(b)) or abs(a + b - 1.0) > 1e-6:
            raise EffectsError(f"{where}, line {i}: coefficients {a:g} + {b:g} must be finite "
                               f"and sum to 1")
        coeff.append(a)
        effect.append(e)
    return EffectTable((head[0], head[1]), np.asarray(coeff), np.asarray(effect))


@dataclass(frozen=True)
class LinearEffect:
    """effect = ``intercept`` + ``slope`` · c_a, fitted by least squares on ``n`` mixtures."""

    names: tuple[str, str]
    intercept: float
    slope: float
    r2: float
    n: int

    @classmethod
    def fit(cls, table: EffectTable) -> LinearEffect:
        ok = np.isfinite(table.effect)
        c, e = table.coefficient_a[ok], table.effect[ok]
        if len(c) < 2 or np.ptp(c) == 0:
            raise EffectsError(f"{len(c)} mixture(s) with a measured effect and distinct "
                               f"coefficients; a regression needs at least 2")
        slope, intercept = np.polyfit(c, e, 1)
        resid = e - (intercept + slope * c)
        total = float(np.sum((e - e.mean()) ** 2))
        r2 = 1.0 - float(np.sum(resid**2)) / total if total > 0 else 1.0
        return cls(table.names, float(intercept), float(slope), r2, len(c))

    def predict(self, coefficient_a: float | Sequence[float]) -> np.ndarray:
        return self.intercept + self.slope * np.asarray(coefficient_a, dtype=float)

    def coefficients(self, target: float, *, allow_extrapolation: bool = False
                     ) -> dict[str, float]:
        """The mixture {a: c, b: 1 − c} whose predicted effect is ``target``.

        Outside [0, 1] it is an error unless ``allow_extrapolation``, and then a warning
        (§5.2.3: feasibility is not guaranteed outside the demonstrations).
        """
        if not math.isfinite(target):
            raise EffectsError(f"target {target!r} is not a finite number")
        if self.slope == 0:
            raise EffectsError("the effect does not change with the coefficient (slope 0)")
        c = (target - self.intercept) / self.slope
        lo, hi = sorted(float(v) for v in self.predict([0.0, 1.0]))
        if not -1e-9 <= c <= 1 + 1e-9:
            msg = (f"target {target:g} is outside the measured range {lo:.1f}–{hi:.1f}: it "
                   f"needs {self.names[0]}={c:.2f}, {self.names[1]}={1 - c:.2f}")
            if not allow_extrapolation:
                raise EffectsError(msg + "; set allow_extrapolation to generate it anyway")
            warnings.warn(msg + "; feasibility is not guaranteed (§5.2.3)",
                          ExtrapolationWarning, stacklevel=2)
        else:
            c = min(max(c, 0.0), 1.0)
        return {self.names[0]: float(c), self.names[1]: float(1.0 - c)}
