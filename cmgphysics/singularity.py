"""Singularity identification and classification (thesis chapter III).

For a unit direction u, element i is singular when its torque axis is normal to
u, i.e. hhat_i = eps_i (g_i x u) x g_i / |g_i x u| with eps_i = +1 or -1
(eqs. 3.5-3.6).  The 2^n sign patterns give 2^n singular configurations per
direction; sweeping u over the sphere draws the singular surfaces.  The pattern
with all signs equal lies on the saturation envelope; mixed signs are internal.

Classification (eq. 3.7, Bedrossian): with P = diag(u . h_i), N a basis of the
null space of J and Q = N^T P N, Q definite means elliptic (no null motion leaves
the singularity with the momentum kept), indefinite means hyperbolic.

Any number of units n: at a rank m - 1 point N has n - m + 1 columns (2 for the 4-CMG
pyramid, 4 for six units, 1 for three), and Q is that square matrix.  Elliptic means Q
definite on the whole null space: every null direction moves u . h the same way at second
order, so the momentum's level set through the point is that point alone (locally) and no
null motion starts from it.  Hyperbolic: Q indefinite, the level set is the cone
lambda^T Q lambda = 0 of null motions.  For n = 3 the null space at a singularity is one
line and Q a number: every internal singular point of a 3-unit array is elliptic (or
degenerate).  Arrays whose gimbal axes are all normal to one direction (the box, the roofs)
also have rank m - 2 points, where every torque axis is along that direction and the singular
directions form a plane: eq. 3.7 tests one direction, so such a point is reported as
saturation when some u of that plane has every u . h_i > 0 (an edge of the envelope) and as
degenerate otherwise.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from . import measures
from .kinematics import RotorArray


def sign_patterns(n: int) -> np.ndarray:
    """All 2^n sign patterns eps, shape (2^n, n); row 0 is all +1, the last all -1."""
    return np.array(list(itertools.product((1.0, -1.0), repeat=n)))


def _axes(array: RotorArray) -> np.ndarray:
    if array.axes is not None:
        return array.axes
    if array.dim == 2:  # planar arm: every link turns about z
        return np.zeros((2, array.n))
    raise ValueError(f"{array.name} has no rotation axes; singular surfaces need them")


def singular_directions(array: RotorArray, u) -> np.ndarray:
    """Unit vectors (g_i x u) x g_i / |g_i x u|, shape (m, n): hhat_i for eps_i = +1.

    For the planar arm (all axes along z, out of the plane) this is u itself.
    Raises ValueError when u is parallel to a gimbal axis (eq. 3.5 excludes it).
    """
    u = np.asarray(u, dtype=float)
    u = u / np.linalg.norm(u)
    if array.dim == 2 and array.axes is None:
        return np.tile(u[:, None], (1, array.n))
    G = _axes(array)
    gxu = np.cross(G.T, u)                         # (n, 3)
    norms = np.linalg.norm(gxu, axis=1)
    if np.any(norms < 1e-12):
        i = int(np.argmin(norms))
        raise ValueError(f"u = {u} is parallel to gimbal axis {i + 1}; eq. 3.5 needs u != +-g_i")
    d = np.cross(gxu, G.T) / norms[:, None]
    return d.T


def singular_angles(array: RotorArray, u, eps) -> np.ndarray:
    """Gimbal angles of the singular configuration for direction u and signs eps (eq. 3.6)."""
    hhat = singular_directions(array, u) * np.asarray(eps, dtype=float)
    return np.arctan2(np.sum(array.b * hhat, axis=0), np.sum(array.a * hhat, axis=0))


def singular_momenta(array: RotorArray, u) -> tuple[np.ndarray, np.ndarray]:
    """Momenta of all 2^n singular configurations for direction u.

    Returns (patterns (2^n, n), momenta (2^n, m)): momenta[k] = sum_i w_i eps_ki d_i.
    """
    pats = sign_patterns(array.n)
    D = singular_directions(array, u) * array.w
    return pats, pats @ D.T


def envelope_extent(array: RotorArray, u) -> float:
    """Saturation envelope extent along u: sum_i w_i |g_i x u| (u . h of the all-plus pattern).

    This is max over sigma of u . h: element i's momentum turns in the plane normal to g_i, where
    u . hhat_i is at most |g_i x u|.  Also defined where u lies along a gimbal axis g_k (eq. 3.5
    excludes that direction, and singular_directions refuses it): h_k is then normal to u for every
    sigma_k, its term is 0 and the others keep theirs.  Saturation on a flat face of the envelope
    has its singular direction exactly along an axis.
    """
    if array.axes is not None and array.dim == 3:    # the sum written out in floats (radial_extent's inner loop)
        u0, u1, u2 = (float(x) for x in u)
        norm = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
        u0, u1, u2 = u0 / norm, u1 / norm, u2 / norm
        return sum(w * math.sqrt((g1 * u2 - g2 * u1) ** 2 + (g2 * u0 - g0 * u2) ** 2 + (g0 * u1 - g1 * u0) ** 2)
                   for w, (g0, g1, g2) in zip(array.w.tolist(), array.axes.T.tolist()))
    u = np.asarray(u, dtype=float) / np.linalg.norm(u)
    return float(u @ (singular_directions(array, u) @ array.w))


def surfaces(array: RotorArray, directions: np.ndarray) -> dict[tuple, np.ndarray]:
    """Singular surface points for many directions: {pattern: momenta (k, m)}.

    Directions parallel to a gimbal axis are skipped.
    """
    pats = sign_patterns(array.n)
    out = {tuple(p): [] for p in pats}
    for u in directions:
        try:
            _, H = singular_momenta(array, u)
        except ValueError:
            continue
        for p, h in zip(pats, H):
            out[tuple(p)].append(h)
    return {k: np.array(v) for k, v in out.items()}


@dataclass(frozen=True)
class Classification:
    """Result of :func:`classify`."""

    rank: int
    m: float                 #: manipulability sqrt(det(J J^T))
    u: np.ndarray            #: singular direction (smallest left singular vector)
    h: np.ndarray            #: array momentum
    kind: str                #: nonsingular | saturation | elliptic | hyperbolic | degenerate
    Q_eigenvalues: np.ndarray

    def describe(self, deg: bool = False) -> str:
        u = ", ".join(f"{x:+.4f}" for x in self.u)
        h = ", ".join(f"{x:+.4f}" for x in self.h)
        return (f"rank {self.rank}\nm    {self.m:.6g}\nu    ({u})\n|h|  {np.linalg.norm(self.h):.6g}  h = ({h})\n"
                f"type {self.kind}")


def classify(array: RotorArray, sigma, rtol: float = 1e-8) -> Classification:
    """Rank, m, singular direction and type of the configuration sigma (eq. 3.7).

    A configuration is singular when the smallest singular value of J is below
    ``rtol`` times the largest.  Saturation: every u . h_i > 0 (all signs equal);
    elliptic: Q = N^T P N definite; hyperbolic: Q indefinite; degenerate: Q singular
    (a higher-order test is needed).
    """
    sigma = np.asarray(sigma, dtype=float)
    J = array.jacobian(sigma)
    h = array.momentum(sigma)
    r = measures.rank(J, rtol)
    m = measures.manipulability(J)
    u = measures.singular_direction(J, h)
    if r == array.dim:
        return Classification(r, m, u, h, "nonsingular", np.array([]))
    ptol = 1e-12 * float(np.max(array.w))
    if r < array.dim - 1:       # a plane (or more) of singular directions: eq. 3.7 is for one
        left = np.linalg.svd(J)[0][:, r:]
        outward = _open_half_space(left.T @ (array.element_directions(sigma) * array.w), ptol)
        if outward is not None:
            u = left @ outward
        ev = null_motion_eigenvalues(array, sigma, u, measures.null_space(J, rtol))
        return Classification(r, m, u, h, "saturation" if outward is not None else "degenerate", ev)
    proj = u @ (array.element_directions(sigma) * array.w)       # u . h_i
    ev = null_motion_eigenvalues(array, sigma, u, measures.null_space(J, rtol))
    if np.all(proj > ptol) or np.all(proj < -ptol):
        kind = "saturation"
    else:
        kind = null_motion_kind(ev, 1e-9, ptol)
    return Classification(r, m, u, h, kind, ev)


def _open_half_space(P: np.ndarray, tol: float) -> np.ndarray | None:
    """A unit v with v . p_i > tol for every column p_i of the 2 x n matrix P, or None if there is none.

    The columns lie in an open half-plane exactly when the widest empty arc between their directions
    exceeds pi; v then points away from the middle of that arc.  (More than two rows: None.)
    """
    if P.shape[0] != 2 or np.any(np.hypot(P[0], P[1]) <= tol):
        return None
    ang = np.sort(np.arctan2(P[1], P[0]))
    gaps = np.diff(np.append(ang, ang[0] + 2 * np.pi))
    k = int(np.argmax(gaps))
    if gaps[k] <= np.pi:
        return None
    mid = ang[k] + 0.5 * gaps[k] + np.pi
    v = np.array([np.cos(mid), np.sin(mid)])
    return v if np.all(v @ P > tol) else None


def null_motion_eigenvalues(array: RotorArray, sigma, u, N) -> np.ndarray:
    """Eigenvalues of Q = N^T P N, P = diag(u . h_i), N (n, k) a null-space basis (eq. 3.7)."""
    P = np.diag(u @ (array.element_directions(sigma) * array.w))
    Q = N.T @ P @ N
    return np.linalg.eigvalsh(0.5 * (Q + Q.T))


def null_motion_kind(ev: np.ndarray, rtol: float, atol: float = 0.0) -> str:
    """The eq. 3.7 class of an internal singular point from Q's eigenvalues: degenerate if one is within
    rtol of the largest in magnitude, or within atol of 0 (Q singular; atol catches Q = 0, where every
    eigenvalue is rounding, as for two units of a parallel pair whose momenta cancel), elliptic if Q is
    definite, hyperbolic otherwise."""
    if np.any(np.abs(ev) <= max(rtol * max(np.max(np.abs(ev)), 1e-300), atol)):
        return "degenerate"
    return "elliptic" if np.all(ev > 0) or np.all(ev < 0) else "hyperbolic"


def hull_radial_extent(array: RotorArray, direction, offset=None) -> float:
    """Distance from the origin to the boundary of the momentum set's convex hull along ``direction``.

    The hull is the sum of the discs the elements' momenta sweep, a convex body whose support value
    along a unit u is envelope_extent(u), so the distance is min over u of envelope_extent(u) / (u . d)
    (Nelder-Mead over u near d; scipy).  The set the array can reach is a sum of circles, not of discs,
    and not convex: this is its true distance (:func:`cmgphysics.envelope.radial_extent`) where the set
    is convex along d, and above it in the dimples round the gimbal axes.  ``offset``: the body is
    shifted by it (the momentum of gimbals that have failed and hold their angles), its support value
    then offset . u + envelope_extent(u).
    """
    from scipy.optimize import minimize

    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    shift = np.zeros(array.dim) if offset is None else np.asarray(offset, dtype=float)

    e1 = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    dl, e1l, e2l, sl = d.tolist(), e1.tolist(), e2.tolist(), shift.tolist()

    def ratio(x):       # in floats: Nelder-Mead calls it about 150 times
        a, b = float(x[0]), float(x[1])
        u = [di + a * p + b * q for di, p, q in zip(dl, e1l, e2l)]
        norm = math.sqrt(sum(c * c for c in u))
        u = [c / norm for c in u]
        return (sum(map(float.__mul__, sl, u)) + envelope_extent(array, u)) / sum(map(float.__mul__, u, dl))

    res = minimize(ratio, np.zeros(2), method="Nelder-Mead",
                   options={"xatol": 1e-10, "fatol": 1e-12, "initial_simplex": [[0, 0], [0.2, 0], [0, 0.2]]})
    return float(min(res.fun, ratio(np.zeros(2))))
