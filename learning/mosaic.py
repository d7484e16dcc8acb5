"""MOSAIC modules and controller for the bottle-cap task (thesis §4.2.2–4.3.4, Eqs. 4.3–4.5).

A cycle is an array (n, 3) sampled at 100 Hz with columns ``[s, τ, F]``: s the cap's
displacement within the cycle (rad), τ the turning torque (N·m), F the grip force (N); the
action is a = (τ, F). Each :class:`Module` holds a forward model
p(s_t, s_{t−1}, a_{t−1} | Ω_F) and an inverse model p(s_t, s*_{t+1}, a_{t−1}, a_t | Ω_I), both
:class:`~learning.gmm.GMM`.

The forward model is fitted on (Δs_t, s_{t−1}, τ_{t−1}, F_{t−1}) with Δs_t = s_t − s_{t−1}: a
change of variables with unit Jacobian, so p(η_t | Ω_F) is the same density of the same
point, but the z-scoring and ``reg_covar`` act on the displacement per tick (~0.02 rad)
instead of the whole turn (~2 rad). Fitted on s_t itself with the trainer's ``reg_covar``
(1e-3), s_t given the inputs kept a spread of ~0.036 rad, more than the cap moves in a tick
(on Δs_t: 0.003–0.006 rad), and the forward models could not see how the cap moved
(``forward_increments`` False: models saved before, still read and run).

:class:`MosaicController` weighs the modules by their forward models' likelihoods (Eq. 4.4,
in log space), low-passes these responsibilities (§4.3.4: unfiltered they change too fast on
a real robot), and blends the inverse models' GMR commands (Eq. 4.5). The likelihood it
weighs a module by is the forward model's with the grip marginalised out,
p(Δs_t, s_{t−1}, τ_{t−1} | Ω_F): how the cap moved under the torque is what tells one cap
from another, while the grip is the robot's own command (its hand and cap are not the
demonstrator's). Weighed with the grip, a module whose inverse model asks for more grip
than the demonstrations used became more responsible the more grip it was given, and took
over bottles it had not learnt. It stops and reports ``outside`` (the footnote to Eq. 4.4:
the task is not what was learnt) when every such likelihood vanishes for a few ticks, or
when over a turn no module accounts for the torque that the cap's motion took (the forward
models' ln p(τ_{t−1} | s_t, s_{t−1}), averaged over the turn: in every demonstration turning
the cap took the thread's friction, so a cap that spins with no torque is a task no module
learnt). All modules' components are stacked into one matrix, so a step is one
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
from scipy.special import logsumexp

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
from learning.gmm import GMM, _precision_cholesky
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
    "task_log_likelihood",
    "torque_log_likelihood",
]

FORWARD_COLUMNS = ("ds_t", "s_prev", "tau_prev", "F_prev")  # ds_t = s_t − s_{t−1}
INVERSE_COLUMNS = ("s_t", "s_next", "tau_prev", "F_prev", "tau_t", "F_t")
INVERSE_INPUTS = (0, 1, 2, 3)
_FORWARD_INPUTS = (1, 2, 3)  # Eq. 4.3: ŝ_t = s_{t−1} + E(Δs_t | s_{t−1}, a_{t−1})
_MOTION, _MOTION_TORQUE = (0, 1), (0, 1, 2)  # forward dims: (Δs_t, s_{t−1}) and with τ_{t−1}
_LOG_2PI = math.log(2.0 * math.pi)


def _check_cycle(cycle: Any, name: str) -> np.ndarray:
    c = check_rows(cycle, 3, name)
    if len(c) < 3:
        raise ParameterError(f"{name}: a cycle needs at least 3 samples, found {len(c)}")
    return c


def forward_rows(cycle: Any, *, increments: bool = False) -> np.ndarray:
    """Forward-model rows (n − 1, 4) from a cycle (n, 3): s_t, s_{t−1}, τ_{t−1}, F_{t−1}, or
    with ``increments`` Δs_t = s_t − s_{t−1} in the first column (``FORWARD_COLUMNS``, what
    :func:`fit_module` fits; :meth:`Module.forward_rows` picks the module's own layout)."""
    c = _check_cycle(cycle, "cycle")
    first = c[1:, 0] - c[:-1, 0] if increments else c[1:, 0]
    return np.column_stack([first, c[:-1, 0], c[:-1, 1], c[:-1, 2]])


def inverse_rows(cycle: Any) -> np.ndarray:
    """Inverse-model rows (n − 2, 6): s_t, s_{t+1}, τ_{t−1}, F_{t−1}, τ_t, F_t."""
    c = _check_cycle(cycle, "cycle")
    return np.column_stack([c[1:-1, 0], c[2:, 0], c[:-2, 1], c[:-2, 2], c[1:-1, 1],
                            c[1:-1, 2]])


def _marginal(gmm: GMM, dims: Sequence[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The marginal of ``gmm`` over ``dims``: precision factors (K, d, d), means (K, d) in
    normalised units and per-component log-normalisers that make it a physical density."""
    idx = np.asarray(dims)
    prec, half_log_det = _precision_cholesky(gmm.covariances_[:, idx[:, None], idx],
                                             "a marginal covariance")
    log_norm = (np.log(gmm.weights_) + half_log_det - 0.5 * len(idx) * _LOG_2PI
                - np.log(gmm.data_scale_[idx]).sum())
    return prec, gmm.means_[:, idx], log_norm


def _marginal_log_likelihood(gmm: GMM, X: np.ndarray, dims: Sequence[int]) -> np.ndarray:
    prec, means, log_norm = _marginal(gmm, dims)
    idx = np.asarray(dims)
    z = (X[:, idx] - gmm.data_mean_[idx]) / gmm.data_scale_[idx]
    y = np.einsum("nd,kde->kne", z, prec) - np.einsum("kd,kde->ke", means, prec)[:, None, :]
    out: np.ndarray = logsumexp(log_norm[:, None] - 0.5 * np.einsum("kne,kne->kn", y, y),
                                axis=0)
    return out


def task_log_likelihood(forward: GMM, rows: Any) -> np.ndarray:
    """ln p(Δs_t, s_{t−1}, τ_{t−1} | Ω_F), (n,), of increment forward rows (n, 4): the forward
    likelihood with the grip marginalised out, what the controller weighs a module by."""
    return _marginal_log_likelihood(forward, check_rows(rows, 4, "rows"), _MOTION_TORQUE)


def torque_log_likelihood(forward: GMM, rows: Any) -> np.ndarray:
    """ln p(τ_{t−1} | Δs_t, s_{t−1}, Ω_F), (n,), of increment forward rows (n, 4): how well
    the forward model accounts for the torque that the cap's motion took (1/N·m)."""
    X = check_rows(rows, 4, "rows")
    return (_marginal_log_likelihood(forward, X, _MOTION_TORQUE)
            - _marginal_log_likelihood(forward, X, _MOTION))


@dataclass(eq=False)
class Module:
    """One MOSAIC module: a forward and an inverse GMM and how their sizes were chosen.

    ``forward_train_ll`` holds the log-likelihoods (physical units) the controller weighs the
    module by, of its own training rows: ln p(Δs_t, s_{t−1}, τ_{t−1} | Ω_F) (see
    :func:`task_log_likelihood`), or for a module saved before ln p(η_t | Ω_F);
    ``torque_train_ll`` their :func:`torque_log_likelihood`. The controller's ``outside``
    tests are relative to them. ``forward_increments``: the forward model is on
    ``FORWARD_COLUMNS`` (Δs_t first), else on s_t (models saved before).
    """

    name: str
    forward: GMM
    inverse: GMM
    forward_selection: Selection | None = None
    inverse_selection: Selection | None = None
    forward_train_ll: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    torque_train_ll: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    forward_increments: bool = True

    def forward_rows(self, cycle: Any) -> np.ndarray:
        """A cycle's forward rows in this module's layout (see :func:`forward_rows`)."""
        return forward_rows(cycle, increments=self.forward_increments)

    def to_arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        """Plain arrays under ``prefix`` (e.g. ``"m0."``) for an npz."""
        out: dict[str, np.ndarray] = {f"{prefix}name": np.asarray(self.name),
                                      f"{prefix}forward_train_ll": self.forward_train_ll,
                                      f"{prefix}torque_train_ll": self.torque_train_ll,
                                      f"{prefix}forward_increments":
                                          np.asarray(self.forward_increments)}
        parts: list[tuple[str, Any]] = [("forward.", self.forward), ("inverse.", self.inverse),
                                        ("forward_selection.", self.forward_selection),
                                        ("inverse_selection.", self.inverse_selection)]
        for sub, obj in parts:
            if obj is not None:
                out.update({f"{prefix}{sub}{k}": v for k, v in obj.to_arrays().items()})
        return out

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], prefix: str = "") -> Module:
        """The module :meth:`to_arrays` saved under ``prefix`` (without
        ``forward_increments``: a module saved before, forward model on s_t)."""
        def part(sub: str) -> dict[str, np.ndarray]:
            p = f"{prefix}{sub}"
            return {k[len(p):]: v for k, v in arrays.items() if k.startswith(p)}

        def values(key: str) -> np.ndarray:
            return np.asarray(arrays.get(f"{prefix}{key}", np.zeros(0)), dtype=float)

        require_arrays(arrays, (f"{prefix}name",), "module")
        fs, inv_s = part("forward_selection."), part("inverse_selection.")
        return cls(
            name=str(arrays[f"{prefix}name"]),
            forward=GMM.from_arrays(part("forward.")),
            inverse=GMM.from_arrays(part("inverse.")),
            forward_selection=Selection.from_arrays(fs) if fs else None,
            inverse_selection=Selection.from_arrays(inv_s) if inv_s else None,
            forward_train_ll=values("forward_train_ll"),
            torque_train_ll=values("torque_train_ll"),
            forward_increments=bool(arrays.get(f"{prefix}forward_increments", False)),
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

    The forward model is fitted on ``FORWARD_COLUMNS`` rows (Δs_t first), the inverse on
    ``INVERSE_COLUMNS``. With ``n_components`` None each model's size is chosen by
    :func:`select_n_components` (BIC over ``candidates`` on at most ``max_scan_rows`` strided
    rows, cross-validated with whole cycles as folds, unless ``cross_validate`` is False); an
    int or a (forward, inverse) pair skips the scan. The final fits use every row (timings in
    docs/learning.md).
    """
    if isinstance(cycles, np.ndarray) or len(cycles) == 0:
        raise ParameterError("cycles: expected a non-empty sequence of (n, 3) arrays")
    checked = [_check_cycle(c, f"cycles[{i}]") for i, c in enumerate(cycles)]
    fwd = [forward_rows(c, increments=True) for c in checked]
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
    X_f = np.vstack(fwd)
    return Module(name, forward, inverse, fsel, isel, task_log_likelihood(forward, X_f),
                  torque_log_likelihood(forward, X_f), forward_increments=True)


class Step(NamedTuple):
    """One control step's result.

    action : ndarray (2,)
        a_t = (τ N·m, F N), Eq. 4.5; zeros once the controller has stopped.
    responsibilities : ndarray (M,)
        Low-passed λ_t, summing to 1.
    log_likelihoods : ndarray (M,)
        ln p(Δs_t, s_{t−1}, τ_{t−1} | Ω_F^k) in physical units (the grip marginalised out;
        ln p(η_t | Ω_F^k) for a module saved before).
    outside : bool
        The task is outside what was learnt (now or earlier since :meth:`reset`): the
        controller has stopped, returns a zero action and stays stopped until
        :meth:`MosaicController.reset` (the footnote to Eq. 4.4 ends the control process).
    """

    action: np.ndarray
    responsibilities: np.ndarray
    log_likelihoods: np.ndarray
    outside: bool


# The step variables u, in this order; v = ((u − ref_mean) / ref_scale, 1).
_N_U = 6  # s_t, s_prev, s_target, tau_prev, F_prev, ds_t = s_t − s_prev
_FORWARD_DIMS = {True: (5, 1, 3, 4), False: (0, 1, 3, 4)}  # by Module.forward_increments
_INVERSE_DIMS = (0, 2, 3, 4)


def _quadratic_columns(prec_chol: np.ndarray, means: np.ndarray, log_norm: np.ndarray,
                       dims: Sequence[int], a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Columns (49, K) with ``outer(v, v).ravel() @ W`` = log_norm − ½ (z − μ)ᵀ P (z − μ).

    v = (u, 1) with u (6,) the controller's reference-normalised variables and z = a ⊙ u[dims]
    + b the module's normalised variables; P = U Uᵀ.
    """
    k, n = len(log_norm), _N_U + 1
    # In u-space: z − μ = a ⊙ (u − μ'), so P' = diag(a) P diag(a) and μ' = (μ − b) / a.
    p = prec_chol @ prec_chol.transpose(0, 2, 1)
    p = p * a[None, :, None] * a[None, None, :]
    mu = (means - b) / a
    q = np.zeros((k, n, n))
    idx = np.asarray(dims)
    q[:, idx[:, None], idx] = p
    pm = np.einsum("kij,kj->ki", p, mu)
    q[:, idx, _N_U] = -pm
    q[:, _N_U, idx] = -pm
    q[:, _N_U, _N_U] = np.einsum("ki,ki->k", mu, pm)
    w = -0.5 * q
    w[:, _N_U, _N_U] += log_norm
    return w.reshape(k, n * n).T


def _linear_columns(gmm: GMM, dims: Sequence[int], a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Columns (49, 2K): ``outer(v, v).ravel() @ W`` = each component's Eq. 3.7 mean, physical."""
    k, n = len(gmm.weights_), _N_U + 1
    outs = gmm.out_dims_
    scale_o, mean_o = gmm.data_scale_[outs], gmm.data_mean_[outs]
    # μ̂_k = offset_k + A_k z with z = a ⊙ u + b, then physical = mean_o + scale_o ⊙ μ̂_k.
    lin = gmm.regression_ * a[None, None, :] * scale_o[None, :, None]            # (K, O, I)
    const = mean_o + scale_o * (gmm.offset_ + np.einsum("koi,i->ko", gmm.regression_, b))
    w = np.zeros((k, len(outs), n, n))
    idx = np.asarray(dims)
    w[:, :, idx, _N_U] = lin
    w[:, :, _N_U, _N_U] = const
    return w.reshape(k * len(outs), n * n).T


class MosaicController(Estimator):
    """MOSAIC controller (Eqs. 4.4–4.5) over fitted :class:`Module` s.

    Parameters
    ----------
    rf_cutoff_hz : float or None
        Cut-off of the first-order low-pass on the responsibilities, Hz; None: unfiltered.
    rate_hz : float
        Control rate, Hz (the data's 100 Hz).
    outside_quantile : float
        Per module, the quantile q of its training rows' log-likelihoods (forward, and
        torque given motion) that defines its floors.
    outside_margin_nats : float
        A step is outside when every module's log-likelihood (``Step.log_likelihoods``) is
        below its floor minus this margin (nats): below Q_q(training_k) − margin for every k,
        i.e. Eq. 4.4's denominator is below e^−margin times what training rows give (how
        the default 100 was set: docs/learning.md).
    outside_patience : int
        Consecutive steps that must all be outside before the controller stops (a sensor
        glitch or a stick-slip jerk can drop every likelihood for a tick or two).
    turn_margin_nats : float or None
        The turn test: at each step, the best module's shortfall below its floor of
        ln p(τ_{t−1} | s_t, s_{t−1}, Ω_F^k) (how well it accounts for the torque that the
        cap's motion took); the controller stops when the mean shortfall since
        :meth:`reset` exceeds this many nats. None: no turn test.
    turn_min_steps : int
        Steps since :meth:`reset` before the turn test may stop the controller.

    Attributes
    ----------
    modules_ : list of Module
    names_ : tuple of str
    floors_ : ndarray (M,)
        Q_q(training log-likelihoods) − margin per module.
    turn_floors_ : ndarray (M,)
        Q_q of each module's training ``torque_train_ll``; NaN for a module without them
        (saved before), which the turn test leaves out.
    alpha_ : float
        Low-pass gain per step, 1 − exp(−2π f_c / rate); 1 without a filter.
    """

    _parameter_constraints: ClassVar[dict[str, list[Constraint]]] = {
        "rf_cutoff_hz": [Interval(Real, 0, None, closed="neither"), None],
        "rate_hz": [Interval(Real, 0, None, closed="neither")],
        "outside_quantile": [Interval(Real, 0, 1, closed="both")],
        "outside_margin_nats": [Interval(Real, None, None, closed="neither")],
        "outside_patience": [Interval(Integral, 1, None)],
        "turn_margin_nats": [Interval(Real, None, None, closed="neither"), None],
        "turn_min_steps": [Interval(Integral, 1, None)],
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
        turn_margin_nats: float | None = 30.0,
        turn_min_steps: int = 20,
    ) -> None:
        self.rf_cutoff_hz = rf_cutoff_hz
        self.rate_hz = rate_hz
        self.outside_quantile = outside_quantile
        self.outside_margin_nats = outside_margin_nats
        self.outside_patience = outside_patience
        self.turn_margin_nats = turn_margin_nats
        self.turn_min_steps = turn_min_steps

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
        q = self.outside_quantile
        self.floors_ = np.array([np.quantile(m.forward_train_ll, q)
                                 for m in modules]) - self.outside_margin_nats
        self.turn_floors_ = np.array([np.quantile(m.torque_train_ll, q)
                                      if m.forward_increments and len(m.torque_train_ll)
                                      else np.nan for m in modules])
        fc = self.rf_cutoff_hz
        self.alpha_ = 1.0 if fc is None else 1.0 - math.exp(-2.0 * math.pi * fc / self.rate_hz)
        self._stack(modules)
        self.reset()
        return self

    def _reference(self, modules: list[Module]) -> tuple[np.ndarray, np.ndarray]:
        """Mean and scale (6,) of the step variables, averaged over the modules' scalers."""
        total = np.zeros((2, _N_U))
        count = np.zeros(_N_U)
        for m in modules:
            dims = list(_FORWARD_DIMS[m.forward_increments])
            total[0, dims] += m.forward.data_mean_
            total[1, dims] += m.forward.data_scale_
            count[dims] += 1
        mean, scale = np.zeros(_N_U), np.ones(_N_U)
        used = count > 0
        mean[used], scale[used] = total[0, used] / count[used], total[1, used] / count[used]
        mean[2], scale[2] = mean[0], scale[0]  # s_target is a displacement like s_t
        if not used[0]:
            mean[0] = mean[2] = mean[1]
            scale[0] = scale[2] = scale[1]
        if not used[5]:
            scale[5] = scale[1]
        return mean, scale

    def _stack(self, modules: list[Module]) -> None:
        # Reference normalisation u = (x − ref_mean) / ref_scale of the six step variables
        # keeps the quadratic features well scaled.
        ref_mean, ref_scale = self._reference(modules)
        blocks: dict[str, list[np.ndarray]] = {"fwd": [], "inv": [], "tm": [], "mot": []}
        segs: dict[str, list[np.ndarray]] = {key: [] for key in blocks}
        cols_a = []
        for j, m in enumerate(modules):
            f, inv = m.forward, m.inverse
            fd = list(_FORWARD_DIMS[m.forward_increments])
            a_f = ref_scale[fd] / f.data_scale_
            b_f = (ref_mean[fd] - f.data_mean_) / f.data_scale_
            blocks["fwd"].append(_quadratic_columns(f.prec_chol_, f.means_, f.log_norm_, fd,
                                                    a_f, b_f))
            for key, sub in (("tm", _MOTION_TORQUE), ("mot", _MOTION)):
                s = list(sub)
                blocks[key].append(_quadratic_columns(*_marginal(f, sub), [fd[i] for i in s],
                                                      a_f[s], b_f[s]))
                segs[key].append(np.full(len(f.weights_), j))
            ins = inv.in_dims_
            a_i = ref_scale[list(_INVERSE_DIMS)] / inv.data_scale_[ins]
            b_i = (ref_mean[list(_INVERSE_DIMS)] - inv.data_mean_[ins]) / inv.data_scale_[ins]
            blocks["inv"].append(_quadratic_columns(inv.in_prec_chol_, inv.means_[:, ins],
                                                    inv.in_log_norm_, _INVERSE_DIMS, a_i, b_i))
            cols_a.append(_linear_columns(inv, _INVERSE_DIMS, a_i, b_i))
            segs["fwd"].append(np.full(len(f.weights_), j))
            segs["inv"].append(np.full(len(inv.weights_), j))
        order = ("fwd", "inv", "tm", "mot")
        self._weights = np.ascontiguousarray(np.hstack([c for key in order for c in blocks[key]]
                                                       + cols_a))
        n_mod = len(modules)
        seg = [np.concatenate(segs[key]) for key in order]
        self._n_mod = n_mod
        self._n_f = len(seg[0])
        self._n_i = len(seg[1])
        self._n_logits = sum(len(s) for s in seg)
        self._ref_mean = ref_mean
        self._ref_inv_scale = 1.0 / ref_scale
        # Segment starts for reduceat over the logits [forward | inverse β | torque and motion
        # | motion], one segment per module in each block, and every logit's segment.
        counts = np.concatenate([np.bincount(s, minlength=n_mod) for s in seg])
        self._starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.intp)
        self._seg = np.concatenate([s + b * n_mod for b, s in enumerate(seg)]).astype(np.intp)
        self._seg_i = seg[1].astype(np.intp)
        self._turn_modules = np.flatnonzero(np.isfinite(self.turn_floors_))
        self._task = np.array([m.forward_increments for m in modules])

    def reset(self) -> None:
        """Forget the filtered responsibilities, the turn's evidence and a stop; call at the
        start of each turn."""
        self.check_is_fitted()
        self._lam: np.ndarray | None = None
        self._stopped = False
        self._below = 0
        self._turn_sum = 0.0
        self._turn_steps = 0

    @property
    def stopped(self) -> bool:
        """Whether a step since :meth:`reset` was outside what was learnt."""
        self.check_is_fitted()
        return self._stopped

    @property
    def turn_shortfall_nats(self) -> float:
        """The turn test's statistic: the mean since :meth:`reset` of the best module's
        shortfall below its floor of ln p(τ_{t−1} | s_t, s_{t−1}) (0 before a step)."""
        self.check_is_fitted()
        return self._turn_sum / self._turn_steps if self._turn_steps else 0.0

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
        v = np.array((s_t, s_prev, s_target, a[0], a[1], s_t - s_prev, 1.0), dtype=float)
        if not np.isfinite(v).all():
            bad = [n for n, x in zip(("s_t", "s_prev", "s_target", "tau_prev", "F_prev"), v,
                                     strict=False) if not math.isfinite(x)]
            raise ParameterError(f"step: non-finite {', '.join(bad)}")
        v[:_N_U] -= self._ref_mean
        v[:_N_U] *= self._ref_inv_scale
        r = np.outer(v, v).ravel() @ self._weights
        logits = r[: self._n_logits]
        # Per-segment log-sum-exp: forward log-likelihoods, inverse β sums, and the forward
        # marginals over (Δs, s_prev, τ_prev) and (Δs, s_prev), one value per module in each.
        mx = np.maximum.reduceat(logits, self._starts)
        e = np.exp(logits - mx[self._seg])
        sums = np.add.reduceat(e, self._starts)
        per = (mx + np.log(sums)).reshape(4, self._n_mod)
        ll = np.where(self._task, per[2], per[0])
        # Eq. 4.4 in log space, then the first-order low-pass (§4.3.4), renormalised.
        raw = np.exp(ll - ll.max())
        raw /= raw.sum()
        lam = self._lam
        if lam is None:
            lam = raw
        else:
            lam = lam + self.alpha_ * (raw - lam)
            lam /= lam.sum()
        if self._outside(ll, per[2] - per[3]):
            self._stopped = True
            return Step(np.zeros(2), lam, ll, True)
        self._lam = lam.copy()  # the caller may keep or change what it is given
        # Eq. 4.5: a_t = Σ_k λ_k Σ_c β_c μ̂_c, with β the within-module GMR weights (Eq. 3.10).
        n_f, n_i = self._n_f, self._n_i
        w = e[n_f:n_f + n_i] * (lam / sums[self._n_mod:2 * self._n_mod])[self._seg_i]
        action = w @ r[self._n_logits:].reshape(-1, 2)
        return Step(action, lam, ll, False)

    def _outside(self, ll: np.ndarray, torque_ll: np.ndarray) -> bool:
        """Both tests on this step's forward log-likelihoods (M,) and ln p(τ | motion) (M,)."""
        # A sensor glitch or a stick-slip jerk can drop every likelihood for a tick or two; the
        # task is declared outside only after ``outside_patience`` such steps in a row.
        self._below = 0 if bool((ll >= self.floors_).any()) else self._below + 1
        k = self._turn_modules
        if len(k):
            self._turn_sum += float((self.turn_floors_[k] - torque_ll[k]).min())
            self._turn_steps += 1
        turn = (self.turn_margin_nats is not None and self._turn_steps >= self.turn_min_steps
                and self._turn_sum / self._turn_steps > self.turn_margin_nats)
        return self._stopped or self._below >= self.outside_patience or turn

    # ------------------------------------------------------------------ arrays

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Hyperparameters and every module's arrays (prefixes ``m0.``, ``m1.``…)."""
        self.check_is_fitted()
        fc, tm = self.rf_cutoff_hz, self.turn_margin_nats
        out: dict[str, np.ndarray] = {
            "module_names": np.asarray(self.names_, dtype=str),
            "rf_cutoff_hz": np.asarray(np.nan if fc is None else float(fc)),
            "rate_hz": np.asarray(float(self.rate_hz)),
            "outside_quantile": np.asarray(float(self.outside_quantile)),
            "outside_margin_nats": np.asarray(float(self.outside_margin_nats)),
            "outside_patience": np.asarray(int(self.outside_patience)),
            "turn_margin_nats": np.asarray(np.nan if tm is None else float(tm)),
            "turn_min_steps": np.asarray(int(self.turn_min_steps)),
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
        tm = float(arrays.get("turn_margin_nats", 30.0))
        ctl = cls(rf_cutoff_hz=None if math.isnan(fc) else fc,
                  rate_hz=float(arrays["rate_hz"]),
                  outside_quantile=float(arrays["outside_quantile"]),
                  outside_margin_nats=float(arrays["outside_margin_nats"]),
                  outside_patience=int(arrays.get("outside_patience", 1)),
                  turn_margin_nats=None if math.isnan(tm) else tm,
                  turn_min_steps=int(arrays.get("turn_min_steps", 20)))
        names = [str(n) for n in np.asarray(arrays["module_names"]).reshape(-1)]
        modules = [Module.from_arrays(arrays, f"m{i}.") for i in range(len(names))]
        for i, (m, n) in enumerate(zip(modules, names, strict=True)):
            if m.name != n:
                raise ParameterError(f"controller arrays: module {i} is {m.name!r}, expected {n!r}")
        return ctl.fit(modules)
