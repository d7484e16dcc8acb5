"""Time registration of a noisy hand path to a precise one (a skeleton to mocap).

Arrays in, arrays out; times in s, positions in m. The camera's pose relative to the mocap
world is unknown, so every residual is taken after the best rigid fit (Kabsch).
"""

from __future__ import annotations

import numpy as np

__all__ = ["coarse_lag", "interp_rows", "kabsch", "register"]


def coarse_lag(tm: np.ndarray, pm: np.ndarray, tk: np.ndarray, pk: np.ndarray) -> float:
    """Device time (s) of common t = 0 from the hands' distance-from-mean signals (FFT xcorr)."""
    dt = 0.01
    dm = np.linalg.norm(pm - pm.mean(axis=0), axis=1)
    dk = np.linalg.norm(pk - pk.mean(axis=0), axis=1)
    gm = np.arange(tm[0], tm[-1], dt)
    gk = np.arange(tk[0], tk[-1], dt)
    a = np.interp(gm, tm, dm)
    b = np.interp(gk, tk, dk)
    a, b = a - a.mean(), b - b.mean()
    n = int(2 ** np.ceil(np.log2(len(a) + len(b))))
    xc = np.fft.irfft(np.fft.rfft(b, n) * np.conj(np.fft.rfft(a, n)), n)
    lag = int(np.argmax(xc))
    if lag > n // 2:
        lag -= n
    # b[i + lag] ≈ a[i]: device time gk[0] + (i + lag)·dt matches common gm[0] + i·dt.
    return float(gk[0] + lag * dt - gm[0])


def register(tk: np.ndarray, pk: np.ndarray, tm: np.ndarray, pm: np.ndarray,
              drift_prior_ppm: float) -> tuple[float, float, float] | None:
    """Time map ``tk → tk·(1 + rate) + shift`` that best matches the hand path ``pk`` to ``pm``.

    Gauss-Newton on the residual after the best rigid camera→world fit (Kabsch) at each step;
    the rate has a zero-mean Gaussian prior of σ ``drift_prior_ppm`` (0 fixes it), so this is a
    MAP estimate. ``tk``/``tm`` (n,)/(m,) s, ``pk``/``pm`` (n, 3)/(m, 3) m. Returns (shift s,
    rate, 1-σ of the shift s) or None when the path does not constrain them.
    """
    vm = np.gradient(pm, tm, axis=0)
    x = np.zeros(2)  # shift s, rate (dimensionless)
    for _ in range(12):
        tt = tk * (1.0 + x[1]) + x[0]
        sel = (tt > tm[0]) & (tt < tm[-1])
        if sel.sum() < 30:
            return None
        target = interp_rows(tt[sel], tm, pm)
        vel = interp_rows(tt[sel], tm, vm)
        rot, trans = kabsch(pk[sel], target)
        r = pk[sel] @ rot.T + trans - target
        norm = np.linalg.norm(r, axis=1)
        inlier = norm < 3.0 * 1.4826 * float(np.median(norm))  # glitches out
        v, rr = vel[inlier], r[inlier]
        jac = np.stack([v.ravel(), (v * tk[sel][inlier, None]).ravel()], axis=1)
        noise_var = float(np.mean(rr**2)) or 1e-12
        normal = jac.T @ jac / noise_var
        rhs = jac.T @ rr.ravel() / noise_var
        if drift_prior_ppm > 0:
            normal[1, 1] += 1.0 / (drift_prior_ppm * 1e-6) ** 2
            rhs[1] -= x[1] / (drift_prior_ppm * 1e-6) ** 2
        else:
            normal[1, 1], rhs[1], normal[0, 1], normal[1, 0] = 1.0, 0.0, 0.0, 0.0
        try:
            step = np.linalg.solve(normal, rhs)
        except np.linalg.LinAlgError:
            return None
        step[0] = float(np.clip(step[0], -0.02, 0.02))
        x += step
        if abs(step[0]) < 1e-6 and abs(step[1]) < 1e-7:
            break
    if abs(x[0]) >= 0.1:
        return None
    return float(x[0]), float(x[1]), float(np.sqrt(np.linalg.inv(normal)[0, 0]))


def interp_rows(t: np.ndarray, tp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(t, tp, fp[:, k]) for k in range(fp.shape[1])], axis=1)


def kabsch(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and translation minimising Σ|R a + p − b|²."""
    ma, mb = a.mean(axis=0), b.mean(axis=0)
    u, _, vt = np.linalg.svd((a - ma).T @ (b - mb))
    d = np.eye(3)
    d[2, 2] = np.sign(np.linalg.det(vt.T @ u.T))
    rot = vt.T @ d @ u.T
    return rot, mb - rot @ ma
