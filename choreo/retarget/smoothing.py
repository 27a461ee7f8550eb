"""One Gauss-Newton step of a least-squares fit over a whole trajectory, with smoothness terms.

The cost over frames t = 0..T-1 of unknowns x_t (n,) is::

    sum_t f_t(x_t) + lambda_vel/2 sum_t |x_{t+1} - x_t|^2 + lambda_acc/2 sum_t |x_{t+1} - 2 x_t + x_{t-1}|^2

where each f_t is given by its Gauss-Newton Hessian H_t (n, n) and gradient g_t (n,). The normal
equations are block-banded (bandwidth 2n), so one step costs O(T n^3) with a banded Cholesky
(``scipy.linalg.solveh_banded``) instead of O((T n)^3).
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.linalg import LinAlgError, solveh_banded

FIXED_WEIGHT = 1e8  # diagonal weight that pins a variable (an active joint limit) in place


def temporal_diagonals(frames: int, lambda_vel: float, lambda_acc: float) -> list[np.ndarray]:
    """Diagonals 0, 1, 2 of ``lambda_vel D1'D1 + lambda_acc D2'D2`` (T x T), as arrays."""
    out = [np.zeros(frames), np.zeros(max(frames - 1, 0)), np.zeros(max(frames - 2, 0))]
    if frames >= 2 and lambda_vel > 0:
        d1 = sparse.diags([-np.ones(frames - 1), np.ones(frames - 1)], [0, 1], shape=(frames - 1, frames))
        m = (d1.T @ d1).tocsr() * lambda_vel
        for k in (0, 1):
            out[k] += m.diagonal(k)
    if frames >= 3 and lambda_acc > 0:
        d2 = sparse.diags([np.ones(frames - 2), -2 * np.ones(frames - 2), np.ones(frames - 2)], [0, 1, 2],
                          shape=(frames - 2, frames))
        m = (d2.T @ d2).tocsr() * lambda_acc
        for k in (0, 1, 2):
            out[k] += m.diagonal(k)
    return out


def smoothed_step(hessian: np.ndarray, gradient: np.ndarray, x: np.ndarray, lambda_vel: float,
                  lambda_acc: float, damping: float, fixed: np.ndarray | None = None,
                  diagonals: list[np.ndarray] | None = None) -> np.ndarray:
    """The Gauss-Newton step dx (T, n) for the smoothed cost at ``x`` (T, n).

    ``hessian`` (T, n, n) and ``gradient`` (T, n) are the per-frame terms; ``damping`` is added to
    the diagonal (Levenberg); ``fixed`` (T, n) marks variables that must not move (their step is 0).
    """
    frames, n = x.shape
    if lambda_vel == 0 and lambda_acc == 0:
        return _framewise_step(hessian, gradient, damping, fixed)
    diag = diagonals if diagonals is not None else temporal_diagonals(frames, lambda_vel, lambda_acc)
    width = 2 * n if frames >= 3 else n
    size = frames * n
    band = np.zeros((width + 1, size))
    # per-frame blocks: entry (tn + a, tn + b), b >= a, sits at band[width - (b - a), tn + b]
    for a in range(n):
        for b in range(a, n):
            band[width - (b - a), b::n] += hessian[:, a, b]
    band[width] += damping
    # temporal coupling of each variable with itself k frames later
    for k in range(3):
        if k * n > width or diag[k].size == 0:
            continue
        coeff = np.repeat(diag[k], n)  # length (T - k) n, variable-major within a frame
        band[width - k * n, k * n:] += coeff
    rhs = -gradient.reshape(-1)
    xs = x.reshape(-1)
    # + temporal gradient: (lambda L) x
    tx = diag[0].repeat(n) * xs
    for k in (1, 2):
        if diag[k].size:
            c = np.repeat(diag[k], n)
            tx[:-k * n] += c * xs[k * n:]
            tx[k * n:] += c * xs[:-k * n]
    rhs = rhs - tx
    if fixed is not None:
        f = fixed.reshape(-1)
        band[width, f] += FIXED_WEIGHT
        rhs[f] = 0.0
    try:
        step = solveh_banded(band, rhs, check_finite=False)
    except LinAlgError:
        band[width] += 1e-3 + 10 * damping
        step = solveh_banded(band, rhs, check_finite=False)
    return step.reshape(frames, n)


def _framewise_step(hessian: np.ndarray, gradient: np.ndarray, damping: float,
                    fixed: np.ndarray | None) -> np.ndarray:
    """Independent Gauss-Newton steps per frame (no smoothness terms): batched n x n solves."""
    n = hessian.shape[1]
    h = hessian + damping * np.eye(n)
    rhs = -gradient
    if fixed is not None:
        h[:, range(n), range(n)] += FIXED_WEIGHT * fixed
        rhs = np.where(fixed, 0.0, rhs)
    return np.linalg.solve(h, rhs[:, :, None])[:, :, 0]
