"""Singularity measures of a Jacobian (thesis chapter IV.1 and V).

All functions take J of shape (m, n) with m <= n.
"""
from __future__ import annotations

import math
from operator import mul

import numpy as np

from . import linalg
from .kinematics import RotorArray


def gram(J: np.ndarray) -> np.ndarray:
    """J J^T, shape (m, m)."""
    return J @ J.T


def manipulability(J: np.ndarray) -> float:
    """m = sqrt(det(J J^T)), eq. 4.3 (units of J to the power m)."""
    return float(np.sqrt(max(np.linalg.det(gram(J)), 0.0)))


def smallest_singular_value(J: np.ndarray) -> float:
    """Smallest singular value of J."""
    return float(np.linalg.svd(J, compute_uv=False)[-1])


def singular_direction(J: np.ndarray, f: np.ndarray | None = None) -> np.ndarray:
    """Unit left singular vector u of the smallest singular value of J.

    At a singularity u . t_i = 0 for every element: no output is possible along u.
    The sign of u is chosen so that u . f >= 0 when the momentum f is given and
    not orthogonal to u, and otherwise so that its largest component is positive.
    """
    U, _, _ = np.linalg.svd(J)
    u = U[:, -1]
    ref = float(u @ f) if f is not None else 0.0
    if abs(ref) <= 1e-12 * max(1.0, float(np.linalg.norm(f)) if f is not None else 1.0):
        ref = u[np.argmax(np.abs(u))]
    return -u if ref < 0 else u


def null_vector(J: np.ndarray) -> np.ndarray:
    """Generalized cross product null vector of an (m, m+1) Jacobian (docs/theory.md).

    N_i = (-1)^(i+1) det(J with column i removed) (1-based i).  J N = 0, |N| = m
    (Cauchy-Binet), and N is a smooth function of sigma, unlike an SVD basis.
    Accepts a batch of Jacobians (..., m, m+1).
    """
    m, n = J.shape[-2:]
    if n != m + 1:
        raise ValueError(
            f"the generalized cross product needs n = m + 1 columns (one degree of redundancy); "
            f"got a {m}x{n} Jacobian")
    keep = np.array([[j for j in range(n) if j != i] for i in range(n)])   # (n, m)
    minors = np.linalg.det(np.swapaxes(J[..., keep], -3, -2))             # (..., n)
    signs = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    return signs * minors


def null_space(J: np.ndarray, rtol: float = 1e-9) -> np.ndarray:
    """Orthonormal basis of the null space of J, shape (n, n - rank), from the SVD."""
    _, s, Vt = np.linalg.svd(J)
    tol = rtol * max(s[0], 1e-300)
    rank = int(np.sum(s > tol))
    return Vt[rank:].T


def rank(J: np.ndarray, rtol: float = 1e-9) -> int:
    """Numerical rank of J relative to its largest singular value."""
    s = np.linalg.svd(J, compute_uv=False)
    return int(np.sum(s > rtol * max(s[0], 1e-300)))


def extended_jacobian(J: np.ndarray) -> np.ndarray:
    """J_e = [J; N^T] of the proposed law (eq. 5.3b) with N the unit null vector."""
    N = null_vector(J)
    norm = np.linalg.norm(N)
    Nhat = N / norm if norm > 0 else N
    return np.vstack([J, Nhat])


def det_extended_jacobian(J: np.ndarray) -> float:
    """det(J_e) of eq. 5.3b with the unit null vector: |det(J_e)| = m (the corollary of ch. V).

    The sign is (-1)^(n+1) for the generalized cross product orientation (negative
    for the 4-CMG array).  Returns 0 at a singularity.
    """
    N = null_vector(J)
    norm = np.linalg.norm(N)
    if norm == 0.0:
        return 0.0
    # Expansion along the last row: det([J; N^T]) = (-1)^(n+1) |N|^2, so with N/|N|:
    n = J.shape[1]
    return float((-1.0) ** (n + 1) * norm)


def manipulability_gradient(array: RotorArray, sigma, J: np.ndarray | None = None) -> np.ndarray:
    """Gradient of det(J J^T) and of m with respect to sigma (:func:`gradients_of_m`, as arrays).

    Returns
    -------
    grad_det, grad_m : ndarray, shape (n,)
    """
    sigma = np.asarray(sigma, dtype=float).tolist()
    J = array.momentum_jacobian(sigma)[1] if J is None else np.asarray(J, dtype=float).tolist()
    grad_det, grad_m = gradients_of_m(array, sigma, J, linalg.gram(J))
    return np.array(grad_det), np.array(grad_m)


def gradients_of_m(array: RotorArray, sigma: list, J: list, M: list) -> tuple[list, list]:
    """(grad det(J J^T), grad m) of one configuration in plain floats, given J(sigma) and M = J J^T.

    Uses d det(M)/d sigma_i = 2 c_i^T adj(M) j_i with j_i the i-th column of J and c_i = d j_i /
    d sigma_i = -w_i hhat_i.  The adjugate keeps the formula finite at a singularity (where grad m
    itself is undefined; it is returned as grad det / (2 m) with m floored at 1e-12).  The SteeringLaw
    FMU's compiled kernels repeat these operations (fmus/native/kernels.c).
    """
    adj = linalg.adjugate(M)
    scale = 2.0 * max(math.sqrt(max(linalg.det(M), 0.0)), 1e-12)
    grad_det, grad_m = [], []
    for i, ((w, a, b), s) in enumerate(zip(array._elements, sigma)):
        c, sn = w * math.cos(s), w * math.sin(s)
        ci = [-(ar * c + br * sn) for ar, br in zip(a, b)]
        v = [sum(map(mul, row, [Jr[i] for Jr in J])) for row in adj]        # adj(M) j_i
        g = 2.0 * sum(map(mul, ci, v))
        grad_det.append(g)
        grad_m.append(g / scale)
    return grad_det, grad_m


def adjugate(M: np.ndarray) -> np.ndarray:
    """Adjugate (transposed cofactor matrix) of 1x1, 2x2 or 3x3 matrices, batched over leading axes."""
    k = M.shape[-1]
    if M.ndim == 2 and k <= 3:      # one matrix: plain floats
        return np.array(linalg.adjugate(M.tolist()))
    if k == 1:
        return np.ones_like(M)
    if k == 2:
        a, b, c, d = M[..., 0, 0], M[..., 0, 1], M[..., 1, 0], M[..., 1, 1]
        return np.stack([np.stack([d, -b], -1), np.stack([-c, a], -1)], -2)
    if k == 3:      # linalg.adjugate's formulas on the batch (np.cross's axis handling costs ~20 us a call)
        adj = np.empty_like(M)
        for i, row in enumerate(linalg.adjugate([[M[..., i, j] for j in range(3)] for i in range(3)])):
            for j, x in enumerate(row):
                adj[..., i, j] = x
        return adj
    raise ValueError(f"adjugate implemented for up to 3x3 matrices, got {k}x{k}")
