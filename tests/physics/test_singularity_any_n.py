"""Singularity analysis (thesis chapter III) on every array of the registry, checked against quantities
computed another way: the envelope by brute-force maximization, the elliptic/hyperbolic test by whether the
momentum's level set through the point is isolated, and points classified by hand."""
import numpy as np
import pytest
from scipy.optimize import least_squares, minimize

from cmgphysics import measures
from cmgphysics.kinematics import GEOMETRIES, PYRAMID_SKEW_DEG
from cmgphysics.singularity import (classify, envelope_extent, hull_radial_extent, sign_patterns, singular_angles,
                                    singular_momenta, surfaces)

KEYS = sorted(GEOMETRIES)
BETA = np.radians(PYRAMID_SKEW_DEG)
C, S = np.cos(BETA), np.sin(BETA)
PAIRED = ["box", "roof4", "roof6"]          # every unit has a parallel (box: antiparallel) partner


def rng(*seed):
    return np.random.default_rng([7031, *seed])


def unit(v):
    return np.asarray(v, dtype=float) / np.linalg.norm(v)


def wheels(key):
    """Unequal wheels, so that a term given to the wrong unit would show."""
    n = GEOMETRIES[key].n
    return np.linspace(0.7, 1.6, n)


def directions(arr, count, seed, margin=0.05):
    """Random unit u, at least `margin` away from every gimbal axis (eq. 3.5 excludes u = +-g_i)."""
    r = rng(arr.n, seed)
    out = []
    while len(out) < count:
        u = unit(r.normal(size=3))
        if np.min(np.linalg.norm(np.cross(arr.axes.T, u), axis=1)) > margin:
            out.append(u)
    return out


def level_set_gap(arr, s0, radius, starts, r, stop=None):
    """min over |sigma - s0| = radius of |h(sigma) - h(s0)|, divided by radius^2 (least squares from random
    starts; stop: return at the first start below it).

    Independent of Q: about (1/2) min|eig Q| at an elliptic point, where the momentum's level set through
    s0 is s0 alone, and about 0 at a hyperbolic one, where null motions leave along a cone."""
    h0 = arr.momentum(s0)

    def f(x):
        return arr.momentum(s0 + radius * x / np.linalg.norm(x)) - h0

    def jac(x):
        nx = np.linalg.norm(x)
        xh = x / nx
        return arr.jacobian(s0 + radius * xh) @ (radius * (np.eye(x.size) - np.outer(xh, xh)) / nx)

    best = np.inf
    for _ in range(starts):
        res = least_squares(f, r.normal(size=arr.n), jac=jac, xtol=1e-15, ftol=1e-15, gtol=1e-15)
        best = min(best, np.linalg.norm(res.fun) / radius ** 2)
        if stop is not None and best < stop:
            break
    return best


# --------------------------------------------------------------------------- the 2^n sign patterns

@pytest.mark.parametrize("key", KEYS)
def test_every_sign_pattern_is_singular_about_u(key):
    arr = GEOMETRIES[key].array(wheels(key))
    n = arr.n
    for u in directions(arr, 3, 1):
        pats, H = singular_momenta(arr, u)
        assert pats.shape == (2 ** n, n) and len({tuple(p) for p in pats}) == 2 ** n
        np.testing.assert_array_equal(sign_patterns(n), pats)
        for eps, h in zip(pats, H):
            sigma = singular_angles(arr, u, eps)
            np.testing.assert_allclose(u @ arr.torque_axes(sigma), 0.0, atol=1e-12)     # no torque along u
            assert measures.rank(arr.jacobian(sigma)) <= 2
            np.testing.assert_allclose(arr.momentum(sigma), h, atol=1e-12)
            # eq. 3.6: hhat_i = eps_i (g_i x u) x g_i / |g_i x u|
            d = np.cross(np.cross(arr.axes.T, u), arr.axes.T)
            np.testing.assert_allclose(arr.element_directions(sigma), (eps[:, None] * d / np.linalg.norm(d, axis=1)[:, None]).T,
                                       atol=1e-12)
            # every unit is at its largest (eps = +1) or smallest (-1) u . h_i
            np.testing.assert_allclose(u @ (arr.element_directions(sigma) * arr.w),
                                       eps * arr.w * np.linalg.norm(np.cross(arr.axes.T, u), axis=1), atol=1e-12)


@pytest.mark.parametrize("key", KEYS)
def test_internal_surfaces_lie_inside_the_envelope(key):
    """Every pattern's momentum h satisfies v . h <= E(v) for every direction v (the envelope bounds a
    convex body with support function E); the all-plus pattern touches it along u, the mixed ones do
    not (some unit points against u)."""
    arr = GEOMETRIES[key].array(wheels(key))
    probes = [unit(v) for v in rng(arr.n, 2).normal(size=(300, 3))]
    E = np.array([envelope_extent(arr, v) for v in probes])
    for u in directions(arr, 2, 3):
        pats, H = singular_momenta(arr, u)
        assert np.all(np.array(probes) @ H.T <= E[:, None] + 1e-12)
        assert u @ H[0] == pytest.approx(envelope_extent(arr, u), rel=1e-13)
        mixed = ~(np.all(pats == 1, axis=1) | np.all(pats == -1, axis=1))
        # a flipped unit costs 2 h_i |g_i x u| > 2 min(h) 0.05 (directions() keeps |g_i x u| > 0.05)
        assert np.all(H[mixed] @ u < envelope_extent(arr, u) - 2 * np.min(arr.w) * 0.05 * (1 - 1e-9))
    # surfaces(): one cloud per pattern
    cloud = surfaces(arr, np.array(directions(arr, 5, 4)))
    assert len(cloud) == 2 ** arr.n and all(v.shape == (5, 3) for v in cloud.values())


# --------------------------------------------------------------------------- the envelope

@pytest.mark.parametrize("key", KEYS)
def test_envelope_extent_is_the_sum_and_the_maximum(key):
    """E(u) = sum_i h_i |g_i x u| (written out here), the all-plus pattern's u . h, and the largest u . h(sigma)
    a random multi-start optimizer over all n angles at once finds (and no random sigma exceeds it).
    Directions include every gimbal axis, where eq. 3.5 has no singular configuration."""
    arr = GEOMETRIES[key].array(wheels(key))
    r = rng(arr.n, 5)
    us = [unit(v) for v in r.normal(size=(4, 3))] + [arr.axes[:, k] for k in range(arr.n)]
    for u in us:
        extent = envelope_extent(arr, u)
        assert extent == pytest.approx(sum(w * np.linalg.norm(np.cross(g, u)) for w, g in zip(arr.w, arr.axes.T)),
                                       rel=1e-13)
        if np.min(np.linalg.norm(np.cross(arr.axes.T, u), axis=1)) > 1e-6:
            assert u @ singular_momenta(arr, u)[1][0] == pytest.approx(extent, rel=1e-13)
        best = -np.inf
        for x0 in r.uniform(-np.pi, np.pi, (6, arr.n)):
            res = minimize(lambda s: -(u @ arr.momentum(s)), x0, jac=lambda s: -(u @ arr.jacobian(s)), method="BFGS",
                           options={"gtol": 1e-12})
            best = max(best, -res.fun)
        assert best == pytest.approx(extent, abs=1e-9)
        sample = r.uniform(-np.pi, np.pi, (5000, arr.n))
        H = (arr.element_directions(sample[:, None, :]) * arr.w).sum(axis=2)
        assert np.max(H @ u) <= extent + 1e-12


@pytest.mark.parametrize("key", KEYS)
def test_radial_extent_is_where_the_ray_leaves_the_body(key):
    """hull_radial_extent(d) = min over v of E(v) / (v . d) (the ray t d stays inside while v . t d <= E(v) for
    every v), found here by another optimizer: the best of 800 random v, then a random search around it
    with a shrinking radius.  t d is inside for every probe, and the two minima agree."""
    arr = GEOMETRIES[key].array(wheels(key))
    r = rng(arr.n, 6)

    def ratio(v):
        v = unit(v)
        return envelope_extent(arr, v) / (v @ d) if v @ d > 1e-9 else np.inf

    for d in [unit(v) for v in rng(arr.n, 7).normal(size=(3, 3))]:
        t = hull_radial_extent(arr, d)
        assert 0 < t <= envelope_extent(arr, d) + 1e-12
        probes = r.normal(size=(800, 3))
        values = np.array([ratio(v) for v in probes])
        assert np.min(values) >= t * (1 - 1e-9)          # t d is inside the body
        best_v, best = probes[int(np.argmin(values))], float(np.min(values))
        for radius in np.geomspace(0.3, 1e-9, 60):
            trial = best_v + radius * r.normal(size=(25, 3))
            vals = [ratio(v) for v in trial]
            k = int(np.argmin(vals))
            if vals[k] < best:
                best_v, best = trial[k], vals[k]
        assert best == pytest.approx(t, rel=1e-7)


# --------------------------------------------------------------------------- elliptic or hyperbolic

@pytest.mark.parametrize("key", KEYS)
def test_classification_agrees_with_the_level_set(key):
    """For n - 3 > 1 null directions Q = N^T P N is a matrix; elliptic means Q definite on the whole null
    space.  Where classify says elliptic, the momentum's level set through the point is isolated (the
    gap is (1/2) min|eig Q|, to 20 %); where it says hyperbolic, points of the level set lie at any small
    distance (the gap is below 5 % of min|eig Q|).  Points from random directions and patterns, and the
    one-unit-flipped patterns, where the elliptic points of pyramids lie, and patterns alike in pairs."""
    arr = GEOMETRIES[key].array(1.0)
    r = rng(arr.n, 8)
    seen = {"elliptic": 0, "hyperbolic": 0}
    for u in directions(arr, 12, 9):
        candidates = [r.choice([1.0, -1.0], arr.n), np.where(np.arange(arr.n) == r.integers(arr.n), -1.0, 1.0)]
        if arr.n % 2 == 0:          # units 2k+1, 2k+2 alike (a roof's pairs of equal signs)
            candidates.append(np.repeat(r.choice([1.0, -1.0], arr.n // 2), 2))
        for eps in candidates:
            if np.all(eps == eps[0]):
                continue
            sigma = singular_angles(arr, u, eps)
            c = classify(arr, sigma)
            assert c.rank == 2 and c.Q_eigenvalues.shape == (arr.n - 2,)
            if c.kind not in seen or seen[c.kind] >= 4:
                continue
            lam = np.min(np.abs(c.Q_eigenvalues))
            if c.kind == "elliptic":
                assert level_set_gap(arr, sigma, 1e-3, 6, r) == pytest.approx(0.5 * lam, rel=0.2)
            else:
                assert level_set_gap(arr, sigma, 1e-3, 6, r, stop=0.05 * lam) < 0.05 * lam
            seen[c.kind] += 1
    assert seen["hyperbolic"] > 0 or key == "pyramid3"
    if key in ("pyramid3", "pyramid4", "pyramid5", "pyramid6"):
        assert seen["elliptic"] > 0
    if key == "pyramid3":
        assert seen["hyperbolic"] == 0


def test_three_units_have_only_elliptic_internal_singularities():
    """n = 3: one null direction at a singular point, Q = sum_i P_ii N_i^2 a number; here never 0."""
    arr = GEOMETRIES["pyramid3"].array(wheels("pyramid3"))
    for u in directions(arr, 30, 10):
        for eps in sign_patterns(3)[1:-1]:
            sigma = singular_angles(arr, u, eps)
            c = classify(arr, sigma)
            N = measures.null_space(arr.jacobian(sigma))[:, 0]
            P = u @ (arr.element_directions(sigma) * arr.w)
            assert c.kind == "elliptic"
            assert abs(c.Q_eigenvalues[0]) == pytest.approx(abs(np.sum(P * N ** 2)), rel=1e-9)


def test_pyramid3_point_by_hand():
    """u = z, eps = (+, +, -): hhat_i = eps_i (z - c g_i)/s, so h = (-c, -sqrt(3) c, s) and the null vector is
    eps / sqrt 3 (the torque axes eps_i (sin phi_i, -cos phi_i, 0) balance): Q = s/3, elliptic."""
    arr = GEOMETRIES["pyramid3"].array(1.0)
    sigma = singular_angles(arr, [0.0, 0.0, 1.0], [1.0, 1.0, -1.0])
    np.testing.assert_allclose(np.degrees(sigma), [90.0, 90.0, -90.0], atol=1e-12)
    c = classify(arr, sigma)
    assert c.kind == "elliptic" and c.rank == 2
    np.testing.assert_allclose(c.h, [-C, -np.sqrt(3) * C, S], atol=1e-12)
    np.testing.assert_allclose(c.Q_eigenvalues, [S / 3], rtol=1e-9)


def test_pyramid6_zero_momentum_point_by_hand_is_degenerate():
    """u = z, alternating signs (the 6-unit analogue of the 4-pyramid's hyperbolic (90, -90, 90, -90) deg):
    h = 0; with y_i = eps_i x_i the null space is span{1, cos 2phi, sin 2phi, cos 3phi} over phi_i = (i-1) 60
    deg and P = s diag(eps), eps = cos 3phi, so Q = s [[0, 1], [1, 0]] (+) 0: eigenvalues -s, 0, 0, s.
    Q is singular, and the second-order test decides nothing."""
    arr = GEOMETRIES["pyramid6"].array(1.0)
    sigma = singular_angles(arr, [0.0, 0.0, 1.0], [1.0, -1.0] * 3)
    np.testing.assert_allclose(np.degrees(sigma), [90.0, -90.0] * 3, atol=1e-12)
    c = classify(arr, sigma)
    np.testing.assert_allclose(c.h, 0.0, atol=1e-14)
    np.testing.assert_allclose(np.sort(c.Q_eigenvalues), [-S, 0.0, 0.0, S], atol=1e-12)
    assert c.kind == "degenerate"


@pytest.mark.parametrize("key", PAIRED)
def test_arrays_of_parallel_pairs_have_no_elliptic_internal_point(key):
    """For every internal pattern Q is not definite: a pair with opposite signs gives the null vector
    e_i + e_j (their torque axes are opposite) with Q = P_ii + P_jj = 0; if every pair has equal signs,
    e_i - e_j of each pair is a null vector with Q = 2 P_ii of that pair's sign, and an internal pattern
    has pairs of both signs.  (Box: antiparallel axes, the same with sigma's sign reversed.)  Checked
    over all 2^n patterns."""
    arr = GEOMETRIES[key].array(1.0)
    kinds = set()
    for u in directions(arr, 6, 11):
        for eps in sign_patterns(arr.n)[1:-1]:
            kinds.add(classify(arr, singular_angles(arr, u, eps)).kind)
    assert "elliptic" not in kinds and "hyperbolic" in kinds and "degenerate" in kinds


def test_cancelling_pairs_are_degenerate_not_rounding():
    """The box with both antiparallel pairs cancelling (h = 0): the null space is {e1 - e3, e2 - e4}, each
    with Q = 0, so Q = 0 and every eigenvalue is rounding; classify says degenerate whatever their signs."""
    arr = GEOMETRIES["box"].array(1.0)
    for u in directions(arr, 10, 12):
        c = classify(arr, singular_angles(arr, u, [1.0, 1.0, -1.0, -1.0]))
        np.testing.assert_allclose(c.h, 0.0, atol=1e-14)
        assert np.max(np.abs(c.Q_eigenvalues)) < 1e-14 and c.kind == "degenerate"


# --------------------------------------------------------------------------- rank m - 2

def _angles_for(arr, D):
    return np.arctan2(np.sum(arr.b * D, axis=0), np.sum(arr.a * D, axis=0))


@pytest.mark.parametrize("key, ridge", [("roof4", [1.0, 0.0, 0.0]), ("roof6", [1.0, 0.0, 0.0]), ("box", [0.0, 0.0, 1.0])])
def test_rank_one_points_of_arrays_with_coplanar_gimbal_axes(key, ridge):
    """With every gimbal axis normal to one direction r, spin axes hhat_i = +-(r x g_i)/|r x g_i| put every
    torque axis along r: rank 1, a plane of singular directions.  Such a point is on the envelope (an edge)
    exactly when some u of that plane has every u . h_i > 0; then classify reports saturation with such a
    u, and u . h = E(u).  Otherwise: degenerate."""
    arr = GEOMETRIES[key].array(wheels(key))
    r = np.array(ridge)
    base = np.cross(r, arr.axes.T).T
    base /= np.linalg.norm(base, axis=0)
    rgen = rng(arr.n, 13)
    e1 = unit(np.cross(r, [0.3, 0.5, 0.7]))
    a = np.linspace(0, 2 * np.pi, 3601)[:, None]
    v = np.cos(a) * e1 + np.sin(a) * np.cross(r, e1)        # the plane normal to r, every 0.1 deg
    kinds = set()
    for signs in [np.ones(arr.n)] + [rgen.choice([1.0, -1.0], arr.n) for _ in range(20)]:
        sigma = _angles_for(arr, base * signs)
        c = classify(arr, sigma)
        assert c.rank == 1
        np.testing.assert_allclose(np.cross(arr.torque_axes(sigma).T, r), 0.0, atol=1e-12)
        # independent: the unit momenta projected on the plane normal to r lie in an open half-plane?
        proj = (arr.element_directions(sigma) * arr.w) - np.outer(r, r @ (arr.element_directions(sigma) * arr.w))
        on_envelope = np.max(np.min(v @ proj, axis=1)) > 1e-9
        kinds.add(c.kind)
        if on_envelope:
            assert c.kind == "saturation"
            assert abs(c.u @ r) < 1e-12 and np.all(c.u @ (arr.element_directions(sigma) * arr.w) > 0)
            assert c.u @ c.h == pytest.approx(envelope_extent(arr, c.u), rel=1e-12)
        else:
            assert c.kind == "degenerate"
    assert kinds == {"saturation", "degenerate"}
