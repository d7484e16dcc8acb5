"""MOSAIC modules and controller for the bottle-cap task (thesis §4.2.2–4.3.4, Eqs. 4.3–4.5).

A cycle is an array (n, 3) sampled at 100 Hz with columns ``[s, τ, F]``: s the cap's
displacement within the cycle (rad), τ the turning torque (N·m), F the grip force (N); the
action is a = (τ, F). Each :class:`Module` holds a forward model
p(s_t, s_{t−1}, a_{t−1} | Ω_F) and an inverse model p(s_t, s*_{t+1}, a_{t−1}, a_t | Ω_I), both
:class:`~learning.gmm.GMM`.

:class:`MosaicController` weighs the modules by their forward models' likelihoods (Eq. 4.4,
in log space), low-passes these responsibilities (§4.3.4: unfiltered they change too fast on
a real robot), and blends the inverse models' GMR commands (Eq. 4.5). When every forward
likelihood vanishes (the footnote to Eq. 4.4: the task is not what was learnt) it reports
``outside`` and stops. All modules' components are stacked into one matrix, so a step is one
matrix-vector product over quadratic features plus a few reductions.

Module building and the controller stay in one module: they share the row layouts
(``FORWARD_COLUMNS``, ``INVERSE_COLUMNS``) and read together against §4.2–4.3.

Example
-------
>>> from services.sim.bottle.demonstration import make_bottle_demonstration     # doctest: +SKIP
>>> modules = [fit_module(cycles, name="cluster_1"), ...]          # doctest: +SKIP
>>> ctl = MosaicController(rf_cutoff_hz=2.0).fit(modules)          # doctest: +SKIP
>>> out = ctl.step(s_t=0.1, s_prev=0.09, a_prev=(1.2, 25.0), s_target=0.11)  # doctest: +SKIP
>>> out.action, out.responsibilities, out.outside                 # doctest: +SKIP
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, NamedTuple

import numpy as np

from learning.base import (
    Constraint,
    Estimator,
    Integral,
    Interval,
    Real,
    check_rows,
    require_arrays,
)
from learning.errors import ParameterError
from learning.gmm import GMM
from learning.model_selection import DEFAULT_CANDIDATES, Selection, select_n_components

__all__ = [
    "FORWARD_COLUMNS",
    "INVERSE_COLUMNS",
    "INVERSE_INPUTS",
    "Module",
    "MosaicController",
    "Step",
    "fit_module",
    "forward_rows",
    "inverse_rows",
]

FORWARD_COLUMNS = ("s_t", "s_prev", "tau_prev", "F_prev")
INVERSE_COLUMNS = ("s_t", "s_next", "tau_prev", "F_prev", "tau_t", "F_t")
INVERSE_INPUTS = (0, 1, 2, 3)
_FORWARD_INPUTS = (1, 2, 3)  # Eq. 4.3: ŝ_t = E(s_t | s_{t−1}, a_{t−1})


def _check_cycle(cycle: Any, name: str) -> np.ndarray:
    c = check_rows(cycle, 3, name)
    if len(c) < 3:
        raise ParameterError(f"{name}: a cycle needs at least 3 samples, found {len(c)}")
    return c


def forward_rows(cycle: Any) -> np.ndarray:
    """Forward-model rows (n − 1, 4): s_t, s_{t−1}, τ_{t−1}, F_{t−1} from a cycle (n, 3)."""
    c = _check_cycle(cycle, "cycle")
    return np.column_stack([c[1:, 0], c[:-1, 0], c[:-1, 1], c[:-1, 2]])


def inverse_rows(cycle: Any) -> np.ndarray:
    """Inverse-model rows (n − 2, 6): s_t, s_{t+1}, τ_{t−1}, F_{t−1}, τ_t, F_t."""
    c = _check_cycle(cycle, "cycle")
    return np.column_stack([c[1:-1, 0], c[2:, 0], c[:-2, 1], c[:-2, 2], c[1:-1, 1],
                            c[1:-1, 2]])


@dataclass(eq=False)
class Module:
    """One MOSAIC module: a forward and an inverse GMM and how their sizes were chosen.

    ``forward_train_ll`` holds the forward model's log-likelihoods (physical units) of its
    own training rows; the controller's ``outside`` test is relative to them.
    """

    name: str
    forward: GMM
    inverse: GMM
    forward_selection: Selection | None = None
    inverse_selection: Selection | None = None
    forward_train_ll: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)

    def to_arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        """Plain arrays under ``prefix`` (e.g. ``"m0."``) for an npz."""
        out: dict[str, np.ndarray] = {f"{prefix}name": np.asarray(self.name),
                                      f"{prefix}forward_train_ll": self.forward_train_ll}
        parts: list[tuple[str, Any]] = [("forward.", self.forward), ("inverse.", self.inverse),
                                        ("forward_selection.", self.forward_selection),
                                        ("inverse_selection.", self.inverse_selection)]
        for sub, obj in parts:
            if obj is not None:
                out.update({f"{prefix}{sub}{k}": v for k, v in obj.to_arrays().items()})
        return out

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], prefix: str = "") -> Module:
        """The module :meth:`to_arrays` saved under ``prefix``."""
        def part(sub: str) -> dict[str, np.ndarray]:
            p = f"{prefix}{sub}"
            return {k[len(p):]: v for k, v in arrays.items() if k.startswith(p)}

        require_arrays(arrays, (f"{prefix}name",), "module")
        fs, inv_s = part("forward_selection."), part("inverse_selection.")
        return cls(
            name=str(arrays[f"{prefix}name"]),
            forward=GMM.from_arrays(part("forward.")),
            inverse=GMM.from_arrays(part("inverse.")),
            forward_selection=Selection.from_arrays(fs) if fs else None,
            inverse_selection=Selection.from_arrays(inv_s) if inv_s else None,
            forward_train_ll=np.asarray(arrays.get(f"{prefix}forward_train_ll", np.zeros(0)),
                                        dtype=float),
        )


def fit_module(
    cycles: Sequence[Any],
    *,
    name: str,
    n_components: int | tuple[int, int] | None = None,
    candidates: tuple[int, ...] = DEFAULT_CANDIDATES,
    max_scan_rows: int = 800,
    reg_covar: float = 1e-4,
    random_state: int = 0,
    cross_validate: bool = True,
) -> Module:
    """Fit a module's forward and inverse GMMs on ``cycles`` (each (n, 3): s rad, τ N·m, F N).

    With ``n_components`` None each model's size is chosen by :func:`select_n_components`
    (BIC over ``candidates`` on at most ``max_scan_rows`` strided rows, cross-validated with
    whole cycles as folds, unless ``cross_validate`` is False); an int or a (forward,
    inverse) pair skips the scan. The final
    fits use every row (timings in docs/learning.md).
    """
    if isinstance(cycles, np.ndarray) or len(cycles) == 0:
        raise ParameterError("cycles: expected a non-empty sequence of (n, 3) arrays")
    checked = [_check_cycle(c, f"cycles[{i}]") for i, c in enumerate(cycles)]
    fwd = [forward_rows(c) for c in checked]
    inv = [inverse_rows(c) for c in checked]
    sizes: list[int | None]
    if n_components is None:
        sizes = [None, None]
    elif isinstance(n_components, tuple):
        sizes = list(n_components)
    else:
        sizes = [n_components, n_components]
    fitted: list[tuple[GMM, Selection | None]] = []
    for rows, k, ins in ((fwd, sizes[0], _FORWARD_INPUTS), (inv, sizes[1], INVERSE_INPUTS)):
        X = np.vstack(rows)
        groups = np.concatenate([np.full(len(r), i) for i, r in enumerate(rows)])
        sel = None
        if k is None:
            sel = select_n_components(X, candidates, groups=groups, max_rows=max_scan_rows,
                                      reg_covar=reg_covar, random_state=random_state,
                                      cross_validate=cross_validate)
            k = sel.n_components
        gmm = GMM(k, input_dims=ins, reg_covar=reg_covar, random_state=random_state).fit(X)
        fitted.append((gmm, sel))
    (forward, fsel), (inverse, isel) = fitted
    return Module(name, forward, inverse, fsel, isel, forward.log_likelihood(np.vstack(fwd)))


class Step(NamedTuple):
    """One control step's result.

    action : ndarray (2,)
        a_t = (τ N·m, F N), Eq. 4.5; zeros once the controller has stopped.
    responsibilities : ndarray (M,)
        Low-passed λ_t, summing to 1.
    log_likelihoods : ndarray (M,)
        ln p(η_t | Ω_F^k) in physical units.
    outside : bool
        Every forward likelihood vanished (now or earlier since :meth:`reset`): the
        controller has stopped, returns a zero action and stays stopped until
        :meth:`MosaicController.reset` (the footnote to Eq. 4.4 ends the control process).
    """

    action: np.ndarray
    responsibilities: np.ndarray
    log_likelihoods: np.ndarray
    outside: bool


def _quadratic_columns(prec_chol: np.ndarray, means: np.ndarray, log_norm: np.ndarray,
                       dims: Sequence[int], a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Columns (36, K) with ``outer(v, v).ravel() @ W`` = log_norm − ½ (z − μ)ᵀ P (z − μ).

    v = (u, 1) with u (5,) the controller's reference-normalised variables and z = a ⊙ u[dims]
    + b the module's normalised variables; P = U Uᵀ.
    """
    k = len(log_norm)
    # In u-space: z − μ = a ⊙ (u − μ'), so P' = diag(a) P diag(a) and μ' = (μ − b) / a.
    p = prec_chol @ prec_chol.transpose(0, 2, 1)
    p = p * a[None, :, None] * a[None, None, :]
    mu = (means - b) / a
    q = np.zeros((k, 6, 6))
    idx = np.asarray(dims)
    q[:, idx[:, None], idx] = p
    pm = np.einsum("kij,kj->ki", p, mu)
    q[:, idx, 5] = -pm
    q[:, 5, idx] = -pm
    q[:, 5, 5] = np.einsum("ki,ki->k", mu, pm)
    w = -0.5 * q
    w[:, 5, 5] += log_norm
    return w.reshape(k, 36).T


def _linear_columns(gmm: GMM, dims: Sequence[int], a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Columns (36, 2K): ``outer(v, v).ravel() @ W`` = each component's Eq. 3.7 mean, physical."""
    k = len(gmm.weights_)
    outs = gmm.out_dims_
    scale_o, mean_o = gmm.data_scale_[outs], gmm.data_mean_[outs]
    # μ̂_k = offset_k + A_k z with z = a ⊙ u + b, then physical = mean_o + scale_o ⊙ μ̂_k.
    lin = gmm.regression_ * a[None, None, :] * scale_o[None, :, None]            # (K, O, I)
    const = mean_o + scale_o * (gmm.offset_ + np.einsum("koi,i->ko", gmm.regression_, b))
    w = np.zeros((k, len(outs), 6, 6))
    idx = np.asarray(dims)
    w[:, :, idx, 5] = lin
    w[:, :, 5, 5] = const
    return w.reshape(k * len(outs), 36).T


class MosaicController(Estimator):
    """MOSAIC controller (Eqs. 4.4–4.5) over fitted :class:`Module` s.

    Parameters
    ----------
    rf_cutoff_hz : float or None
        Cut-off of the first-order low-pass on the responsibilities, Hz; None: unfiltered.
    rate_hz : float
        Control rate, Hz (the data's 100 Hz).
    outside_quantile : float
        Per module, the quantile q of its training rows' forward log-likelihoods that defines
        its floor.
    outside_margin_nats : float
        A step is outside when every module's forward log-likelihood is below its floor minus
        this margin (nats): ln p(η_t | Ω_F^k) < Q_q(training_k) − margin for every k, i.e.
        Eq. 4.4's denominator is below e^−margin times what training rows give (how the
        default 100 was set: docs/learning.md).

    outside_patience : int
        Consecutive steps that must all be outside before the controller stops (a sensor
        glitch or a stick-slip jerk can drop every likelihood for a tick or two).

    Attributes
    ----------
    modules_ : list of Module
    names_ : tuple of str
    floors_ : ndarray (M,)
        Q_q(training log-likelihoods) − margin per module.
    alpha_ : float
        Low-pass gain per step, 1 − exp(−2π f_c / rate); 1 without a filter.
    """

    _parameter_constraints: ClassVar[dict[str, list[Constraint]]] = {
        "rf_cutoff_hz": [Interval(Real, 0, None, closed="neither"), None],
        "rate_hz": [Interval(Real, 0, None, closed="neither")],
        "outside_quantile": [Interval(Real, 0, 1, closed="both")],
        "outside_margin_nats": [Interval(Real, None, None, closed="neither")],
        "outside_patience": [Interval(Integral, 1, None)],
    }
    _fitted_attribute: ClassVar[str] = "modules_"

    def __init__(
        self,
        *,
        rf_cutoff_hz: float | None = 2.0,
        rate_hz: float = 100.0,
        outside_quantile: float = 0.001,
        outside_margin_nats: float = 100.0,
        outside_patience: int = 10,
    ) -> None:
        self.rf_cutoff_hz = rf_cutoff_hz
        self.rate_hz = rate_hz
        self.outside_quantile = outside_quantile
        self.outside_margin_nats = outside_margin_nats
        self.outside_patience = outside_patience

    def fit(self, modules: Sequence[Module]) -> MosaicController:
        """Stack the modules' components; returns ``self`` (the state is reset)."""
        self._validate_params()
        modules = list(modules)
        if not modules:
            raise ParameterError("modules: expected at least one Module")
        for i, m in enumerate(modules):
            f, inv = m.forward, m.inverse
            f.check_is_fitted()
            inv.check_is_fitted()
            if f.n_features_in_ != 4 or inv.n_features_in_ != 6:
                raise ParameterError(f"modules[{i}] ({m.name}): expected a 4-D forward and a 6-D "
                                     f"inverse model, found {f.n_features_in_}-D and "
                                     f"{inv.n_features_in_}-D")
            if tuple(inv.in_dims_.tolist()) != INVERSE_INPUTS:
                raise ParameterError(f"modules[{i}] ({m.name}): the inverse model must condition "
                                     f"on dims {INVERSE_INPUTS}, found {inv.in_dims_.tolist()}")
            if len(m.forward_train_ll) == 0:
                raise ParameterError(f"modules[{i}] ({m.name}): no forward_train_ll to set the "
                                     "outside floor; build modules with fit_module()")
        self.modules_ = modules
        self.names_ = tuple(m.name for m in modules)
        self.floors_ = np.array([np.quantile(m.forward_train_ll, self.outside_quantile)
                                 for m in modules]) - self.outside_margin_nats
        fc = self.rf_cutoff_hz
        self.alpha_ = 1.0 if fc is None else 1.0 - math.exp(-2.0 * math.pi * fc / self.rate_hz)
        self._stack(modules)
        self.reset()
        return self

    def _stack(self, modules: list[Module]) -> None:
        # Reference normalisation u = (x − ref_mean) / ref_scale of the five step variables
        # (s_t, s_prev, s_target, τ_prev, F_prev) keeps the quadratic features well scaled.
        f_dims, i_dims = (0, 1, 3, 4), (0, 2, 3, 4)
        ref_mean = np.zeros(5)
        ref_scale = np.zeros(5)
        for m in modules:
            ref_mean[list(f_dims)] += m.forward.data_mean_
            ref_scale[list(f_dims)] += m.forward.data_scale_
        ref_mean /= len(modules)
        ref_scale /= len(modules)
        ref_mean[2], ref_scale[2] = ref_mean[0], ref_scale[0]
        cols_f, cols_i, cols_a, seg_f, seg_i = [], [], [], [], []
        for j, m in enumerate(modules):
            f, inv = m.forward, m.inverse
            ins = inv.in_dims_
            a_f = ref_scale[list(f_dims)] / f.data_scale_
            b_f = (ref_mean[list(f_dims)] - f.data_mean_) / f.data_scale_
            cols_f.append(_quadratic_columns(f.prec_chol_, f.means_, f.log_norm_, f_dims,
                                             a_f, b_f))
            a_i = ref_scale[list(i_dims)] / inv.data_scale_[ins]
            b_i = (ref_mean[list(i_dims)] - inv.data_mean_[ins]) / inv.data_scale_[ins]
            cols_i.append(_quadratic_columns(inv.in_prec_chol_, inv.means_[:, ins],
                                             inv.in_log_norm_, i_dims, a_i, b_i))
            cols_a.append(_linear_columns(inv, i_dims, a_i, b_i))
            seg_f.append(np.full(len(f.weights_), j))
            seg_i.append(np.full(len(inv.weights_), j))
        self._weights = np.ascontiguousarray(np.hstack(cols_f + cols_i + cols_a))
        sf, si = np.concatenate(seg_f), np.concatenate(seg_i)
        n_f, n_i = len(sf), len(si)
        n_mod = len(modules)
        self._n_logits = n_f + n_i
        self._n_f = n_f
        self._n_mod = n_mod
        self._ref_mean = ref_mean
        self._ref_inv_scale = 1.0 / ref_scale
        # Segment starts for reduceat over [forward logits | inverse logits], and the segment
        # index of every logit.
        counts = np.concatenate([np.bincount(sf, minlength=n_mod),
                                 np.bincount(si, minlength=n_mod)])
        self._starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.intp)
        self._seg = np.concatenate([sf, si + n_mod]).astype(np.intp)
        self._seg_i = si.astype(np.intp)

    def reset(self) -> None:
        """Forget the filtered responsibilities and a stop; call at the start of each turn."""
        self.check_is_fitted()
        self._lam: np.ndarray | None = None
        self._stopped = False
        self._below = 0

    @property
    def stopped(self) -> bool:
        """Whether a step since :meth:`reset` was outside what was learnt."""
        self.check_is_fitted()
        return self._stopped

    def step(self, s_t: float, s_prev: float, a_prev: Any, s_target: float) -> Step:
        """One control step at ``rate_hz``.

        ``s_t``, ``s_prev``: cap displacement now and one step ago, rad; ``a_prev``: the
        previous action (τ N·m, F N); ``s_target``: the desired displacement s*_{t+1}, rad.
        """
        self.check_is_fitted()
        a = np.asarray(a_prev, dtype=float)
        if a.shape != (2,):
            raise ParameterError(f"a_prev: expected (tau, F), shape (2,), found shape "
                                 f"{a.shape}")
        v = np.array((s_t, s_prev, s_target, a[0], a[1], 1.0), dtype=float)
        if not np.isfinite(v).all():
            bad = [n for n, x in zip(("s_t", "s_prev", "s_target", "tau_prev", "F_prev"), v,
                                     strict=False) if not math.isfinite(x)]
            raise ParameterError(f"step: non-finite {', '.join(bad)}")
        v[:5] -= self._ref_mean
        v[:5] *= self._ref_inv_scale
        r = np.outer(v, v).ravel() @ self._weights
        logits = r[: self._n_logits]
        # Per-segment log-sum-exp: forward modules' log-likelihoods, inverse modules' β sums.
        mx = np.maximum.reduceat(logits, self._starts)
        e = np.exp(logits - mx[self._seg])
        sums = np.add.reduceat(e, self._starts)
        n_mod = self._n_mod
        ll = mx[:n_mod] + np.log(sums[:n_mod])
        # Eq. 4.4 in log space, then the first-order low-pass (§4.3.4), renormalised.
        raw = np.exp(ll - ll.max())
        raw /= raw.sum()
        lam = self._lam
        if lam is None:
            lam = raw
        else:
            lam = lam + self.alpha_ * (raw - lam)
            lam /= lam.sum()
        # A sensor glitch or a stick-slip jerk can drop every likelihood for a tick or two; the
        # task is declared outside only after ``outside_patience`` such steps in a row.
        self._below = 0 if bool((ll >= self.floors_).any()) else self._below + 1
        outside = self._stopped or self._below >= self.outside_patience
        if outside:
            self._stopped = True
            return Step(np.zeros(2), lam, ll, True)
        self._lam = lam.copy()  # the caller may keep or change what it is given
        # Eq. 4.5: a_t = Σ_k λ_k Σ_c β_c μ̂_c, with β the within-module GMR weights (Eq. 3.10).
        w = e[self._n_f:] * (lam / sums[n_mod:])[self._seg_i]
        action = w @ r[self._n_logits:].reshape(-1, 2)
        return Step(action, lam, ll, False)

    # ------------------------------------------------------------------ arrays

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Hyperparameters and every module's arrays (prefixes ``m0.``, ``m1.``…)."""
        self.check_is_fitted()
        fc = self.rf_cutoff_hz
        out: dict[str, np.ndarray] = {
            "module_names": np.asarray(self.names_, dtype=str),
            "rf_cutoff_hz": np.asarray(np.nan if fc is None else float(fc)),
            "rate_hz": np.asarray(float(self.rate_hz)),
            "outside_quantile": np.asarray(float(self.outside_quantile)),
            "outside_margin_nats": np.asarray(float(self.outside_margin_nats)),
            "outside_patience": np.asarray(int(self.outside_patience)),
        }
        for i, m in enumerate(self.modules_):
            out.update(m.to_arrays(f"m{i}."))
        return out

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> MosaicController:
        """The fitted controller :meth:`to_arrays` saved."""
        require_arrays(arrays, ("module_names", "rf_cutoff_hz", "rate_hz", "outside_quantile",
                                "outside_margin_nats"), "controller")
        fc = float(arrays["rf_cutoff_hz"])
        ctl = cls(rf_cutoff_hz=None if math.isnan(fc) else fc,
                  rate_hz=float(arrays["rate_hz"]),
                  outside_quantile=float(arrays["outside_quantile"]),
                  outside_margin_nats=float(arrays["outside_margin_nats"]),
                  outside_patience=int(arrays.get("outside_patience", 1)))
        names = [str(n) for n in np.asarray(arrays["module_names"]).reshape(-1)]
        modules = [Module.from_arrays(arrays, f"m{i}.") for i in range(len(names))]
        for i, (m, n) in enumerate(zip(modules, names, strict=True)):
            if m.name != n:
                raise ParameterError(f"controller arrays: module {i} is {m.name!r}, expected {n!r}")
        return ctl.fit(modules)
