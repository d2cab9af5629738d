"""Exact GP regression for the transport residual: SE kernel, analytic Jacobian.

The model is scikit-learn's `GaussianProcessRegressor` with kernel
`ConstantKernel(s2) * RBF(length_scale) + WhiteKernel(noise)` and `normalize_y=False`,
with the outputs (x, y, z of the residual) sharing one kernel: for the same
hyperparameters the mean, standard deviation and log marginal likelihood equal
scikit-learn's (tests check it). What differs is how the hyperparameters are chosen
(`fit`), and that the Jacobian of the mean is analytic and costs one matrix product.

Choosing the hyperparameters, deterministically
-----------------------------------------------
With a handful of keypoints the marginal likelihood is flat along the length-scale
directions the keypoints do not span, so a free anisotropic optimisation returns
whatever the optimiser's start and seed dictate, and the transported path moves by
centimetres between equally likely answers. The fit here is made well-posed:

1. The signal variance s2 is profiled out in closed form (for fixed length scales the
   optimum is the mean of y^T C^-1 y over outputs and points), so only length scales are
   searched.
2. Below `ANISOTROPIC_MIN_POINTS` keypoints the length scale is isotropic: a single
   scalar, searched on a fixed log-spaced grid over the bounds, then on a finer grid
   around the best point (each grid evaluated as one batch). No random start exists to change
   the answer.
3. Ties go to the smoothest map: the objective is the log marginal likelihood minus a
   small penalty `SMOOTH_PRIOR * log(l_max / l)` (a weak prior for long length scales,
   worth 0.05 nats over the default bounds), so a flat likelihood picks the longest
   length scale instead of an arbitrary one, and nearly-equal maxima do not flip with
   sub-millimetre changes of the targets.
4. With `ANISOTROPIC_MIN_POINTS` or more keypoints, per-axis length scales are refined
   from the isotropic optimum by L-BFGS-B on the same objective; a few deterministic
   starts (the optimum, the upper bound, the lower bound) are tried and the best kept,
   ties again to the longer scales.

The same inputs therefore give the same hyperparameters bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_solve, solve_triangular
from scipy.optimize import minimize

ANISOTROPIC_MIN_POINTS = 8
SMOOTH_PRIOR = 0.03  # nats per unit of log length scale
GRID_POINTS = 33
GRID_LEVELS = 2  # final resolution: log(hi/lo) / 32 / 16, 0.31 % of l for the default bounds
S2_BOUNDS = (1e-10, 1e2)


@dataclass(frozen=True)
class Hyper:
    """Kernel hyperparameters: s2 * exp(-|dx / l|^2 / 2) + noise * [x == x']."""

    length_scale: np.ndarray  # (3,)
    signal_var: float
    noise: float


class ResidualGP:
    """A fitted GP over 3-D inputs with vector outputs sharing one kernel."""

    def __init__(self, X: np.ndarray, Y: np.ndarray, hyper: Hyper) -> None:
        self.X = np.ascontiguousarray(X, dtype=float)
        self.Y = np.ascontiguousarray(Y, dtype=float)
        self.hyper = hyper
        ls = np.asarray(hyper.length_scale, dtype=float)
        self._inv_ls = 1.0 / ls
        self._Xs = self.X * self._inv_ls
        K = hyper.signal_var * _corr(self._Xs, self._Xs) + hyper.noise * np.eye(len(X))
        L = np.linalg.cholesky(K)
        # L^-T, so that the variance needs a matrix product rather than a triangular solve
        # with one right-hand side per query point
        self._linv_t = solve_triangular(L, np.eye(len(X)), lower=True, check_finite=False).T
        self.alpha = cho_solve((L, True), self.Y, check_finite=False)  # (K, outputs)
        # for the Jacobian: alpha[i, o] * X[i, d], flattened (K, outputs * 3)
        self._alpha_x = (self.alpha[:, :, None] * self.X[:, None, :]).reshape(len(X), -1)
        # everything predict multiplies k(x, X) by, side by side: one matrix product
        self._w_all = np.ascontiguousarray(np.hstack([self.alpha, self._alpha_x, self._linv_t]))

    def kx(self, x: np.ndarray) -> np.ndarray:
        return self.hyper.signal_var * _corr(x * self._inv_ls, self._Xs)

    def predict(self, x: np.ndarray, jacobian: bool = False, std: bool = False, include_noise: bool = False):
        """Mean (N, outputs); with `jacobian`, d mean / dx (N, outputs, 3); with `std`, (N,).

        The standard deviation is the latent function's; `include_noise` adds the white
        noise as scikit-learn's predict does."""
        x = np.asarray(x, dtype=float)
        kx = self.kx(x)
        m = self.alpha.shape[1]
        if jacobian and std:
            prod = kx @ self._w_all
            mean, p, v = prod[:, :m], prod[:, m : 4 * m], prod[:, 4 * m :]
        else:
            mean = kx @ self.alpha  # (N, outputs)
            p = kx @ self._alpha_x if jacobian else None
            v = kx @ self._linv_t if std else None
        out = [mean]
        if p is not None:
            # d/dx_d k(x, X_i) = -k(x, X_i) (x_d - X_id) / l_d^2, summed against alpha
            p = p.reshape(len(x), m, 3)
            inv2 = self._inv_ls**2
            out.append((p - mean[:, :, None] * x[:, None, :]) * inv2[None, None, :])
        if v is not None:
            var = self.hyper.signal_var - np.einsum("ij,ij->i", v, v)
            if include_noise:
                var = var + self.hyper.noise
            out.append(np.sqrt(np.maximum(var, 0.0)))
        return out[0] if len(out) == 1 else tuple(out)


def _corr(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    # exp(-|a - b|^2 / 2) on pre-scaled inputs, in place on one (N, K) array
    e = A @ B.T  # a.b
    e -= 0.5 * (A * A).sum(1)[:, None]
    e -= 0.5 * (B * B).sum(1)[None, :]  # -|a - b|^2 / 2
    np.minimum(e, 0.0, out=e)
    return np.exp(e, out=e)


def log_marginal_likelihood(X: np.ndarray, Y: np.ndarray, hyper: Hyper) -> float:
    """Summed over outputs, as scikit-learn reports it for multi-output y."""
    Xs = X / np.asarray(hyper.length_scale)
    K = hyper.signal_var * _corr(Xs, Xs) + hyper.noise * np.eye(len(X))
    L = np.linalg.cholesky(K)
    a = cho_solve((L, True), Y)
    n, m = Y.shape
    return float(-0.5 * np.einsum("ij,ij->", Y, a) - m * np.log(np.diag(L)).sum() - 0.5 * n * m * math.log(2 * math.pi))


def _profiled(Xs: np.ndarray, Y: np.ndarray, noise: float) -> tuple[float, float]:
    """(best log likelihood over s2, that s2) for fixed, pre-applied length scales."""
    lml, s2 = _profiled_batch(Xs[None], Y, noise)
    return float(lml[0]), float(s2[0])


def _profiled_batch(Xs: np.ndarray, Y: np.ndarray, noise: float) -> tuple[np.ndarray, np.ndarray]:
    """Profiled log likelihood for a batch of scaled inputs Xs (G, n, 3): one call each."""
    g, n, _ = Xs.shape
    m = Y.shape[1]
    sq = (Xs * Xs).sum(-1)
    d2 = np.maximum(sq[:, :, None] + sq[:, None, :] - 2.0 * Xs @ Xs.transpose(0, 2, 1), 0.0)
    C = np.exp(-0.5 * d2)
    eye = np.eye(n)
    yy = float(np.einsum("ij,ij->", Y, Y))
    s2 = np.full(g, max(yy / (n * m), S2_BOUNDS[0]))
    for _ in range(1):  # fixed point of s2 = y^T (C + noise/s2 I)^-1 y / (n m); noise << s2: one step
        q = _quad(C + (noise / s2)[:, None, None] * eye, Y)[0]
        s2 = np.clip(q / (n * m), *S2_BOUNDS)
    q, logdet = _quad(s2[:, None, None] * C + noise * eye, Y)
    return -0.5 * q - 0.5 * m * logdet - 0.5 * n * m * math.log(2 * math.pi), s2


def _quad(K: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # sum over outputs of y^T K^-1 y, and log det K, for a batch of K (G, n, n)
    L = np.linalg.cholesky(K)
    Z = np.linalg.solve(L, np.broadcast_to(Y, (len(K),) + Y.shape))
    return np.einsum("gij,gij->g", Z, Z), 2.0 * np.log(np.diagonal(L, axis1=1, axis2=2)).sum(1)


def fit(
    X: np.ndarray,
    Y: np.ndarray,
    bounds: tuple[float, float] = (0.1, 0.5),
    noise: float = 1e-8,
    anisotropic: bool | None = None,
) -> Hyper:
    """Choose hyperparameters deterministically (see the module docstring)."""
    X = np.asarray(X, dtype=float)
    Y = np.asarray(Y, dtype=float)
    lo, hi = float(bounds[0]), float(bounds[1])
    if not 0 < lo <= hi:
        raise ValueError(f"length-scale bounds must satisfy 0 < low <= high, got {bounds}")
    n = len(X)
    if float(np.abs(Y).max(initial=0.0)) == 0.0 or n == 1:
        # nothing to learn from (pure rigid motion) or nothing to weigh against: smoothest map
        _lml, s2 = _profiled(X / hi, Y, noise)
        return Hyper(np.full(3, hi), s2, noise)
    llo, lhi = math.log(lo), math.log(hi)

    def objective_iso(logls: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lml, s2 = _profiled_batch(X[None] / np.exp(logls)[:, None, None], Y, noise)
        return -(lml - SMOOTH_PRIOR * (lhi - logls)), s2

    # nested grids, each 16x finer around the best point of the last; deterministic, and
    # ties (a flat likelihood) go to the longest length scale
    a, b = llo, lhi
    logl = lhi
    s2_best = None
    for _ in range(GRID_LEVELS if hi > lo else 0):
        grid = np.linspace(a, b, GRID_POINTS)
        vals, s2s = objective_iso(grid)
        best = vals.min()
        i = int(np.nonzero(vals <= best + 1e-9 * max(1.0, abs(best)))[0].max())
        logl, s2_best = float(grid[i]), float(s2s[i])
        step = (b - a) / (GRID_POINTS - 1)
        a, b = max(llo, logl - step), min(lhi, logl + step)
    ls = np.full(3, math.exp(logl))
    if anisotropic is None:
        anisotropic = n >= ANISOTROPIC_MIN_POINTS
    if anisotropic and hi > lo:

        def objective(logls: np.ndarray) -> float:
            lml, _ = _profiled(X / np.exp(logls), Y, noise)
            return -(lml - SMOOTH_PRIOR * float((lhi - logls).sum()) / 3.0)

        best_x, best_f = np.log(ls), objective(np.log(ls))
        for start in (np.log(ls), np.full(3, lhi), np.full(3, llo)):
            r = minimize(objective, start, method="L-BFGS-B", bounds=[(llo, lhi)] * 3, options={"maxiter": 200})
            if r.fun < best_f - 1e-9 * max(1.0, abs(best_f)) or (
                abs(r.fun - best_f) <= 1e-9 * max(1.0, abs(best_f)) and r.x.sum() > best_x.sum()
            ):
                best_x, best_f = r.x, float(r.fun)
        ls = np.exp(best_x)
        s2_best = None
    if s2_best is None:
        s2_best = _profiled(X / ls, Y, noise)[1]
    return Hyper(ls, s2_best, noise)
