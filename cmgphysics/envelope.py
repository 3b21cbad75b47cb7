"""The momentum envelope along a ray: how far the array's momentum can go along a direction d.

The set the array can reach is R = {h(sigma)} = {sum_i h_i hhat_i(sigma_i)} (eq. 2.4): a sum of
circles, one in the plane normal to each gimbal axis g_i.  Its convex hull is the sum of the discs
those circles bound, with support value E(u) = sum_i h_i |g_i x u| along u
(:func:`cmgphysics.singularity.envelope_extent`), and the hull's distance from the origin along d
is min over u of E(u) / (u . d) (:func:`cmgphysics.singularity.hull_radial_extent`).  R is not
convex: the 4-CMG pyramid's has dimples round its gimbal axes, where the hull's flat face (the
disc of the unit of that axis) holds momenta no sigma gives, that unit's momentum being a circle.

:func:`radial_extent` is R's own distance: the largest t with offset + h(sigma) = t d for some
sigma (offset: the momentum of failed gimbals, which hold their angles).  The point t d is on R's
boundary, so J is singular there (where J has full rank, h maps a neighbourhood of sigma onto one
of h(sigma)).  With u its singular direction every torque axis is normal to u, and (eqs. 3.5-3.6)

    h = sum_i eps_i h_i p_i(u),   p_i(u) = (g_i x u) x g_i / |g_i x u| = (u - (g_i . u) g_i) / |...|

for a sign pattern eps, or u lies along a gimbal axis g_k and the momentum of unit k (and of every
unit parallel to it) is free in the plane normal to g_k: a *face*.  Every such point is reachable,
so t is the outermost crossing of the ray with the 2^n singular surfaces and the faces.

* Surfaces: the roots of the two equations e_a . (offset + H_eps(u)) = 0, e_1 and e_2 normal to d,
  by Newton's method from fixed starts, all patterns at once: a Fibonacci lattice on a hemisphere
  of u (p_i(-u) = -p_i(u) makes (-u, -eps) the point of (u, eps)), and a grid of polar angles
  about each gimbal axis, in which p_k, stiff in u near g_k, is smooth (:class:`_Polar`).  A root is
  kept when its residual is below ROOT_TOL x sum_i h_i: every t returned is exact to that, and the
  angles returned give h(sigma) = t d to it.
* Faces: in closed form, t from the plane g_k . (t d - A) = 0, kept when |t d - A| lies in the
  annulus the free units fill.

The convex hull contains the set, so a reachable point at the hull's distance is the answer: the
saturation surface (all eps_i = +1) and the faces are searched first, and the other patterns only
when neither reaches the hull's distance to HULL_RTOL (in the dimples).

That no crossing is missed rests on the starts.  tests/physics/test_envelope.py holds the result
to a far denser set of starts, to SLSQP from many random starts, to dense sampling of sigma and,
where R is convex along d, to the hull's distance.

Results are cached per (array, direction, offset): scoring asks once per run and direction.  The
orchestrator's scores take the same search compiled (``radial_extent``'s ``compiled``: kernels.c's
envelope_ray, the operations of this module in their order, so the same t).
"""
from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass

import numpy as np

from .kinematics import RotorArray
from .singularity import hull_radial_extent

#: a surface crossing is kept when |the momentum's component normal to d| < ROOT_TOL x sum_i h_i
ROOT_TOL = 1e-11
#: Newton stops on a row once its residual is below CONVERGED x sum_i h_i
CONVERGED = 1e-14
#: starts of the Newton search on the sphere: Fibonacci points on a hemisphere (and _Polar's about the axes)
HEMISPHERE_STARTS = 96
#: Newton iterations: all starts, then the candidates still near a root
COARSE_ITERATIONS = 8
FINE_ITERATIONS = 25
#: after the coarse iterations a start stays a candidate while its residual is below this x sum h_i
CANDIDATE_TOL = 0.05
#: candidates whose chart coordinates agree to this (rad) after the coarse iterations are one
DEDUPLICATE = 1e-5
#: a crossing within this fraction of the hull's distance is taken without the search of every pattern
HULL_RTOL = 1e-9
#: gimbal axes with |g_i x g_j| below this are parallel (one face)
PARALLEL_TOL = 1e-9


@dataclass(frozen=True)
class RayPoint:
    """Where the ray t d leaves the reachable set: t, and a configuration sigma with h(sigma) = t d."""

    t: float                #: the distance along d, N.m.s
    sigma: np.ndarray       #: gimbal angles of the working units there, rad
    u: np.ndarray           #: the singular direction there
    face: bool              #: u lies along a gimbal axis (units free in its plane)


def _dot(a, b):
    """a . b over the last axis (length 3), broadcast, written out: elementwise products and sums give the
    same bits whatever the arrays' sizes and alignment (matmul, einsum and BLAS need not)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _norm(a):
    return np.sqrt(_dot(a, a))


def _wsum(C, p):
    """sum_i C[:, i] p[:, i, :], in order of i."""
    out = C[:, 0, None] * p[:, 0, :]
    for i in range(1, C.shape[1]):
        out = out + C[:, i, None] * p[:, i, :]
    return out


def _rowsum(C):
    """sum_i C[:, i], in order of i."""
    out = C[:, 0]
    for i in range(1, C.shape[1]):
        out = out + C[:, i]
    return out


def _norm2(F):
    """|f| for the rows f = (f_1, f_2) of F."""
    return np.sqrt(F[:, 0] * F[:, 0] + F[:, 1] * F[:, 1])


def _project(H, E):
    """(e_1 . h, e_2 . h) for the rows h of H."""
    return np.stack([_dot(H, E[0]), _dot(H, E[1])], axis=1)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / _norm(v)


def _normal_basis(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    e1 = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 = e1 / _norm(e1)
    return e1, np.cross(d, e1)


def _hemisphere() -> np.ndarray:
    """Start directions (k, 3): a Fibonacci lattice on the hemisphere z >= 0."""
    k = np.arange(HEMISPHERE_STARTS) + 0.5
    z = 1.0 - k / HEMISPHERE_STARTS
    phi = math.pi * (1.0 + 5.0 ** 0.5) * k
    r = np.sqrt(1.0 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _dp(p, qn, G, V):
    """dp_i/du . v for the rows of V (k, 3): (qv - p_i (p_i . qv)) / |q_i|, qv = v - (g_i . v) g_i."""
    qv = V[:, None, :] - _dot(V[:, None, :], G[None])[:, :, None] * G[None]
    return (qv - p * _dot(p, qv)[:, :, None]) / qn[:, :, None]


class _Sphere:
    """The sphere of u, stepped in its tangent plane: H(u) = offset + sum_i C_i p_i(u)."""

    def __init__(self, G, offset, E):
        self.G, self.offset, self.E = G, offset, E

    def starts(self) -> np.ndarray:
        return _hemisphere()

    def evaluate(self, X, C, jacobian=True):
        U = X / _norm(X)[:, None]
        G = self.G
        q = U[:, None, :] - _dot(U[:, None, :], G[None])[:, :, None] * G[None]        # (k, n, 3)
        qn = _norm(q)
        p = q / qn[:, :, None]
        H = self.offset + _wsum(C, p)
        if not jacobian:
            return H, p, qn, U
        E = self.E
        t1 = np.cross(U, np.where((np.abs(_dot(U, E[0])) < 0.9)[:, None], E[0], E[1]))
        t1 = t1 / _norm(t1)[:, None]
        t2 = np.cross(U, t1)
        dH = [_wsum(C, _dp(p, qn, G, t)) for t in (t1, t2)]
        return H, dH, (t1, t2)

    @staticmethod
    def step(X, dx, tangents):
        X = X + dx[:, :1] * tangents[0] + dx[:, 1:] * tangents[1]
        return X / _norm(X)[:, None]

    @staticmethod
    def rounded(X):
        return np.round(X / DEDUPLICATE)


class _Polar:
    """Polar angles (r, a) about a gimbal axis g: u = cos r g + sin r m(a), m(a) = cos a e1 + sin a e2.

    For 0 < r < pi, p_k(u) = m(a) for the unit k of that axis (and every unit parallel to it),
    whatever r: H is smooth in (r, a) also where u nears g, where it is stiff in u, and r = 0 is the
    face circle of unit k.  One chart per axis (parallel axes share one), all searched at once: the
    axis of each row is a row of ``g``.
    """

    RADII = (0.0, 0.02, 0.06, 0.12, 0.2, 0.3)
    ANGLES = 12

    def __init__(self, G, offset, E):
        self.G, self.offset, self.E = G, offset, E
        axes = []
        for g in G:
            if not any(_norm(np.cross(g, x)) < PARALLEL_TOL for x in axes):
                axes.append(g)
        self.axes = np.array(axes)

    def starts(self) -> np.ndarray:
        """Rows (r, a, index of the axis): the grid of RADII x ANGLES about every axis."""
        r, a, k = np.meshgrid(self.RADII, np.linspace(0.0, 2.0 * math.pi, self.ANGLES, endpoint=False),
                              np.arange(len(self.axes)), indexing="ij")
        return np.column_stack([r.ravel(), a.ravel(), k.ravel()])

    def evaluate(self, X, C, jacobian=True):
        r, a = X[:, 0:1], X[:, 1:2]
        g = self.axes[X[:, 2].astype(int)]
        e1 = np.cross(g, np.where((np.abs(g[:, :1]) < 0.9), [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]]))
        e1 = e1 / _norm(e1)[:, None]
        e2 = np.cross(g, e1)
        m = np.cos(a) * e1 + np.sin(a) * e2
        U = np.cos(r) * g + np.sin(r) * m
        G = self.G
        grp = _norm(np.cross(g[:, None, :], G[None])) < PARALLEL_TOL      # (k, n)
        q = U[:, None, :] - _dot(U[:, None, :], G[None])[:, :, None] * G[None]
        qn = np.where(grp, 1.0, _norm(q))
        p = np.where(grp[:, :, None], m[:, None, :], q / qn[:, :, None])
        H = self.offset + _wsum(C, p)
        if not jacobian:
            return H, p, qn, U
        dm = -np.sin(a) * e1 + np.cos(a) * e2
        Cg = np.where(grp, 0.0, C)
        dH_r = _wsum(Cg, _dp(p, qn, G, -np.sin(r) * g + np.cos(r) * m))
        dH_a = _wsum(Cg, _dp(p, qn, G, np.sin(r) * dm)) + _rowsum(C - Cg)[:, None] * dm
        return H, (dH_r, dH_a), None

    @staticmethod
    def step(X, dx, tangents):
        return X + np.column_stack([dx, np.zeros(len(dx))])

    @staticmethod
    def rounded(X):
        return np.column_stack([np.round(X[:, 0] / DEDUPLICATE), np.round((X[:, 1] % (2 * math.pi)) / DEDUPLICATE),
                                X[:, 2]])


def _newton(chart, X, C, iterations, tol=0.0):
    """Newton's method for E . H(x) = 0 in a chart, vectorized over the rows of X and C; a row stops
    once its residual is below tol."""
    E = chart.E
    active = np.arange(len(X))
    for _ in range(iterations):
        H, dH, tangents = chart.evaluate(X[active], C[active])
        F = _project(H, E)                                           # (k, 2)
        going = np.any(np.abs(F) >= tol, axis=1)
        if not np.any(going):
            break
        (a, c), (b, d) = _project(dH[0][going], E).T, _project(dH[1][going], E).T
        F, active = F[going], active[going]
        det = a * d - b * c
        det = np.where(np.abs(det) < 1e-300, 1e-300, det)
        dx = np.column_stack([-(d * F[:, 0] - b * F[:, 1]) / det, -(-c * F[:, 0] + a * F[:, 1]) / det])
        dx *= np.minimum(1.0, 0.3 / np.maximum(np.hypot(dx[:, 0], dx[:, 1]), 1e-300))[:, None]   # <= 0.3 rad
        X[active] = chart.step(X[active], dx, None if tangents is None else [x[going] for x in tangents])
    return X


def _angles(array: RotorArray, V: np.ndarray) -> np.ndarray:
    """Gimbal angles giving unit momentum directions V (3, n) (each normal to its gimbal axis)."""
    return np.arctan2(np.sum(array.b * V, axis=0), np.sum(array.a * V, axis=0))


def _surface_crossings(array, d, offset, scale, saturation_only=False):
    """The best crossing of the ray with the 2^n singular surfaces: (t, sigma, u) or None.

    Without an offset the pattern -eps is the point -H of eps at the same u: half the patterns
    are searched and t = |d . H|.  ``saturation_only``: the all-plus pattern alone (the thesis's
    saturation surface), on the sphere."""
    G = array.axes.T
    E = np.stack(_normal_basis(d))
    symmetric = not np.any(offset)
    if saturation_only:
        pats = np.ones((1, array.n))
    else:
        pats = np.array(list(itertools.product((1.0, -1.0), repeat=array.n - symmetric)))
        if symmetric:
            pats = np.hstack([np.ones((len(pats), 1)), pats])
    pats = pats * array.w
    best = None
    charts = (_Sphere(G, offset, E),) if saturation_only else (_Sphere(G, offset, E), _Polar(G, offset, E))
    for chart in charts:
        X0 = chart.starts()
        X = np.tile(X0, (len(pats), 1))
        C = np.repeat(pats, len(X0), axis=0)
        X = _newton(chart, X, C, COARSE_ITERATIONS)
        keep = _norm2(_project(chart.evaluate(X, C, False)[0], E)) < CANDIDATE_TOL * scale
        if not np.any(keep):
            continue
        # starts that have gone to the same root (the same pattern, x to DEDUPLICATE) are one
        _, first = np.unique(np.column_stack([chart.rounded(X[keep]), C[keep]]), axis=0, return_index=True)
        keep = np.flatnonzero(keep)[first]
        X, C = _newton(chart, X[keep], C[keep], FINE_ITERATIONS, CONVERGED * scale), C[keep]
        H, p, qn, U = chart.evaluate(X, C, False)
        ok = (_norm2(_project(H, E)) < ROOT_TOL * scale) & np.all(qn > 1e-12, axis=1)
        if not np.any(ok):
            continue
        t = _dot(H, d)
        sign = np.where(t < 0, -1.0, 1.0) if symmetric else np.ones(len(t))
        t = t * sign
        k = int(np.flatnonzero(ok)[np.argmax(t[ok])])
        if best is None or t[k] > best[0]:
            V = (p[k] * (sign[k] * np.sign(C[k]))[:, None]).T        # hhat_i = eps_i p_i
            best = (float(t[k]), _angles(array, V), sign[k] * U[k])
    return best


def _free_units(array, free, f):
    """Angles of the units ``free`` (parallel axes, their momenta in one plane) whose momenta sum to f,
    |f| in their annulus.  Exact for one unit (f on its circle) and two (the triangle closed), the
    faces of every geometry of the registry; a third unit and more are laid along +-f first, greedily,
    which need not close the sum exactly (no such table is tested)."""
    w = array.w[free]
    fn = float(_norm(f))
    g = array.axes[:, free[0]]
    if fn > 1e-15:
        x = f / fn
    else:
        x = array.a[:, free[0]]
    y = np.cross(g, x)
    # lay the units past the first two along +-x so that the rest stays in their annulus, then close
    # the triangle of the first two
    rest = fn
    angles = [0.0] * len(w)
    for j in range(2, len(w)):
        s = 1.0 if rest > w[0] + w[1] - 1e-15 or rest - w[j] >= abs(w[0] - w[1]) else -1.0
        angles[j] = 0.0 if s > 0 else math.pi
        rest -= s * w[j]
    if len(w) == 1:
        V = [x]
    else:
        rest = min(max(rest, abs(w[0] - w[1])), w[0] + w[1])
        if rest < 1e-15:
            c0 = 1.0 if w[0] >= w[1] else -1.0
            angles[0], angles[1] = (0.0, math.pi) if c0 > 0 else (math.pi, 0.0)
        else:
            c0 = (rest * rest + w[0] ** 2 - w[1] ** 2) / (2 * rest * w[0])
            a0 = math.acos(max(-1.0, min(1.0, c0)))
            v0 = w[0] * np.array([math.cos(a0), math.sin(a0)])
            v1 = np.array([rest, 0.0]) - v0
            angles[0], angles[1] = a0, math.atan2(v1[1], v1[0])
        V = [math.cos(a) * x + math.sin(a) * y for a in angles]
    sub = array.subset(np.isin(np.arange(array.n), free))
    return _angles(sub, np.column_stack(V))


def _face_crossings(array, d, offset, scale):
    """The best crossing of the ray with the faces (u along a gimbal axis): (t, sigma, u) or None."""
    G = array.axes.T
    n = array.n
    best = None
    done = np.zeros(n, bool)
    for k in range(n):
        if done[k]:
            continue
        g = G[k]
        par = _norm(np.cross(g, G)) < PARALLEL_TOL
        done |= par
        free, fixed = np.flatnonzero(par), np.flatnonzero(~par)
        w = array.w[free]
        r_max = float(np.sum(w))
        r_min = max(0.0, 2.0 * float(np.max(w)) - r_max)
        q = g - _dot(G[fixed], g)[:, None] * G[fixed]
        P = q / _norm(q)[:, None]                                     # (n_fixed, 3)
        pats = np.array(list(itertools.product((1.0, -1.0), repeat=len(fixed)))).reshape(-1, len(fixed))
        A = offset + (_wsum(pats * array.w[fixed], np.broadcast_to(P, (len(pats),) + P.shape))
                      if len(fixed) else np.zeros((1, 3)))           # (patterns, 3)
        gd, gA = float(_dot(g, d)), _dot(A, g)
        if abs(gd) > 1e-12:
            ts = [np.array([x]) for x in gA / gd]
        else:                       # the ray lies in the faces' plane: only where that plane holds it
            ts = []
            for a, ga in zip(A, gA):
                lateral = a - _dot(a, d) * d
                disc = r_max ** 2 - float(_dot(lateral, lateral))
                ts.append(np.array([_dot(a, d) + math.sqrt(disc)]) if abs(ga) < ROOT_TOL * scale and disc >= 0
                          else np.array([]))
        for j, tj in enumerate(ts):
            for t in tj:
                f = t * d - A[j]
                fn = float(_norm(f))
                if r_min - ROOT_TOL * scale <= fn <= r_max + ROOT_TOL * scale and (best is None or t > best[0]):
                    sigma = np.empty(n)
                    sigma[fixed] = _angles(array.subset(~par), (P * pats[j][:, None]).T) if len(fixed) else []
                    sigma[free] = _free_units(array, free, f)
                    best = (float(t), sigma, g.copy())
    return best


def ray_point(array: RotorArray, direction, offset=None) -> RayPoint:
    """Where the ray from the origin along ``direction`` leaves the set the array can reach (module
    docstring): the largest t with offset + h(sigma) = t d, d the unit direction, and such a sigma.

    ``offset``: the momentum of gimbals that have failed and hold their angles (``array`` is then
    the working units).  ValueError if the ray meets no point of the set.  Cached per (array,
    direction, offset).
    """
    d, shift, key = _ray(array, direction, offset)
    hit = _CACHE.get(key)
    if hit is None:
        hit = _kept(_CACHE, key, _ray_point(array, d, shift))
    return hit


#: ray points (and compiled distances) kept, each cache (the oldest dropped first)
CACHE_SIZE = 8192
_CACHE: dict = {}
_COMPILED: dict = {}


def _ray(array: RotorArray, direction, offset) -> tuple[np.ndarray, np.ndarray, tuple]:
    """(d, the offset, the caches' key) of a ray; ValueError for an array without gimbal axes in 3-D."""
    if array.axes is None or array.dim != 3:
        raise ValueError(f"{array.name}: the envelope along a ray needs a 3-D array with gimbal axes")
    d = _unit(direction)
    shift = np.zeros(3) if offset is None else np.asarray(offset, dtype=float) + 0.0
    return d, shift, (array.a.tobytes(), array.b.tobytes(), array.w.tobytes(), array.axes.tobytes(),
                      d.tobytes(), shift.tobytes())


def _kept(cache: dict, key, value):
    if len(cache) >= CACHE_SIZE:
        cache.pop(next(iter(cache)))
    cache[key] = value
    return value


def _ray_point(array: RotorArray, d: np.ndarray, offset: np.ndarray) -> RayPoint:
    """The search of the module docstring, the faces and the saturation surface first: a point of them
    at the hull's distance (to HULL_RTOL) is the answer, as the hull bounds the set."""
    scale = float(np.sum(array.w))
    found = [(x, face) for x, face in ((_surface_crossings(array, d, offset, scale, True), False),
                                       (_face_crossings(array, d, offset, scale), True)) if x is not None]
    if not found or max(x[0] for x, _ in found) < (1.0 - HULL_RTOL) * hull_radial_extent(array, d, offset):
        found += [(x, False) for x in (_surface_crossings(array, d, offset, scale),) if x is not None]
    if not found:
        raise ValueError(f"the ray along {d} meets no momentum the {array.name} can hold")
    (t, sigma, u), face = max(found, key=lambda x: x[0][0])
    return RayPoint(t, sigma, u, face)


def radial_extent(array: RotorArray, direction, offset=None, compiled=None) -> float:
    """The envelope's true distance from the origin along ``direction``: the largest t with
    offset + h(sigma) = t d (:func:`ray_point`), N.m.s.

    ``compiled``: the same search compiled (fmus.kernels.EnvelopeKernels, kernels.c's envelope_ray: the
    Python's operations in its order, so the same t), used where it does not decline; None: in Python.
    Cached as ray_point is."""
    if compiled is None:
        return ray_point(array, direction, offset).t
    d, shift, key = _ray(array, direction, offset)
    if key in _CACHE:
        return _CACHE[key].t
    t = _COMPILED.get(key)
    if t is None:
        ray = compiled.ray(d, shift, *_search_inputs(array.w.tobytes(), array.axes.tobytes(), array.n))
        if ray is None:                 # declined: more units than it takes, or no crossing (ray_point says)
            return ray_point(array, direction, offset).t
        t = _kept(_COMPILED, key, ray[0])
    return t


@functools.lru_cache(maxsize=64)
def _search_inputs(w: bytes, axes: bytes, n: int) -> tuple[np.ndarray, ...]:
    """What the compiled search takes of an array (its wheels w and gimbal axes, as bytes, and n units):
    w, the axes as rows, the sphere's starts, the polar charts' axes and their starts (rows r, a, index of
    the axis), as :class:`_Sphere` and :class:`_Polar` have them; float64 and contiguous, each."""
    G = np.frombuffer(axes).reshape(3, n).T
    polar = _Polar(G, np.zeros(3), None)
    return tuple(np.ascontiguousarray(x, dtype=float) for x in
                 (np.frombuffer(w), G, _hemisphere(), polar.axes, polar.starts()))


def hull_ratio(array: RotorArray, direction, offset=None) -> float:
    """rho_true / rho_hull along ``direction``: :func:`radial_extent` over the convex hull's distance
    (:func:`cmgphysics.singularity.hull_radial_extent`); 1 where the set is convex along the ray, below
    1 in the dimples.  A request held exactly stays on its ray and so reaches at most this fraction of
    the hull's distance."""
    return radial_extent(array, direction, offset) / hull_radial_extent(array, direction, offset)
