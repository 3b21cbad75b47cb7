"""The true envelope along a ray (cmgphysics.envelope): the largest t with offset + h(sigma) = t d,
checked against quantities computed other ways: SLSQP from random starts, a far denser set of Newton
starts, dense sampling of sigma, the convex hull's distance (an upper bound, reached where the set is
convex along d) and the ray's crossing of the thesis's saturation surface (eqs. 3.5-3.6, all eps_i = +1)."""
import numpy as np
import pytest
from scipy.optimize import fsolve, minimize

from cmgphysics import envelope
from cmgphysics.envelope import hull_ratio, radial_extent, ray_point
from cmgphysics.kinematics import GEOMETRIES, pyramid
from cmgphysics.singularity import hull_radial_extent, singular_directions

KEYS = sorted(GEOMETRIES)
PAIRED = ["box", "roof4", "roof6"]          # every unit has a parallel partner: the set is a sum of discs


def rng(*seed):
    return np.random.default_rng([2511, *seed])


def unit(v):
    return np.asarray(v, dtype=float) / np.linalg.norm(v)


def wheels(key):
    """Unequal wheels, so that a term given to the wrong unit would show (but equal for the 3-CMG
    pyramid, which with these wheels cannot hold zero momentum: test_a_ray_that_misses_the_set)."""
    n = GEOMETRIES[key].n
    return np.linspace(0.7, 1.6, n) if n > 3 else np.ones(n)


@pytest.fixture(autouse=True)
def fresh_cache():
    envelope._CACHE.clear()
    yield
    envelope._CACHE.clear()


def slsqp_extent(arr, d, offset=None, starts=60, seed=0):
    """max t subject to offset + h(sigma) = t d, SLSQP from random sigma (each start's t its d . h):
    the best of the runs that end on the ray."""
    d = unit(d)
    off = np.zeros(3) if offset is None else np.asarray(offset, float)
    n, best, r = arr.n, -np.inf, rng(arr.n, seed)
    cons = {"type": "eq", "fun": lambda x: off + arr.momentum(x[:n]) - x[n] * d,
            "jac": lambda x: np.hstack([arr.jacobian(x[:n]), -d[:, None]])}
    for _ in range(starts):
        s0 = r.uniform(-np.pi, np.pi, n)
        x0 = np.append(s0, (off + arr.momentum(s0)) @ d)
        res = minimize(lambda x: -x[n], x0, jac=lambda x: np.append(np.zeros(n), -1.0), constraints=[cons],
                       method="SLSQP", options={"maxiter": 300, "ftol": 1e-13})
        if np.max(np.abs(off + arr.momentum(res.x[:n]) - res.x[n] * d)) < 1e-9:
            best = max(best, res.x[n])
    return best


# --------------------------------------------------------------------------- the figures


def test_pyramid_along_a_gimbal_axis_x_and_z():
    """Pyramid, skew 54.74 deg, h = 1: along a gimbal axis the set holds 2.5226 N.m.s, not the hull's
    2 sqrt 2 = 2.83 (the disc of that unit's flat face); along x and z the two agree (3.1546, 3.2662)."""
    arr = pyramid(1.0)
    for k in range(4):
        for s in (1.0, -1.0):
            assert radial_extent(arr, s * arr.axes[:, k]) == pytest.approx(2.52256, abs=5e-6)
            assert hull_radial_extent(arr, s * arr.axes[:, k]) == pytest.approx(2 * np.sqrt(2), abs=1e-7)
            assert hull_ratio(arr, s * arr.axes[:, k]) == pytest.approx(2.52256 / (2 * np.sqrt(2)), abs=2e-6)
    for d, value in (([1, 0, 0], 3.15458), ([0, 1, 0], 3.15458), ([0, 0, 1], 3.26616), ([0, 0, -1], 3.26616)):
        assert radial_extent(arr, d) == pytest.approx(value, abs=5e-6)
        assert radial_extent(arr, d) == pytest.approx(hull_radial_extent(arr, d), rel=1e-9)


# --------------------------------------------------------------------------- every t is reached


@pytest.mark.parametrize("key", KEYS)
def test_the_angles_returned_put_the_momentum_on_the_ray(key):
    """t is a momentum the array holds: h(sigma) = t d for the sigma returned, to 1e-10 of sum h_i."""
    arr = GEOMETRIES[key].array(wheels(key))
    for d in [unit(v) for v in rng(arr.n, 1).normal(size=(6, 3))] + [unit(arr.axes[:, 0])]:
        p = ray_point(arr, d)
        assert np.max(np.abs(arr.momentum(p.sigma) - p.t * d)) < 1e-10 * np.sum(arr.w)
        assert 0 < p.t <= hull_radial_extent(arr, d) * (1 + 1e-9)


# --------------------------------------------------------------------------- nothing beyond it


@pytest.mark.parametrize("key", ["pyramid3", "pyramid4", "pyramid6", "roof4"])
def test_slsqp_from_random_starts_finds_nothing_farther(key):
    """SLSQP (another method: the constrained maximization over sigma) from 60 random starts: no run that
    ends on the ray gets farther than t, and the best gets to t."""
    arr = GEOMETRIES[key].array(wheels(key))
    for d in [unit(v) for v in rng(arr.n, 2).normal(size=(2, 3))] + [unit(arr.axes[:, 1])]:
        t = radial_extent(arr, d)
        best = slsqp_extent(arr, d)
        assert best <= t + 1e-9
        assert best == pytest.approx(t, abs=1e-7)


@pytest.mark.parametrize("key", ["pyramid3", "pyramid4"])
def test_far_denser_starts_find_the_same_crossing(key, monkeypatch):
    """The Newton search of every pattern from 16 times the starts on the sphere, 2.5 x 3 times the polar
    grid, no merging of candidates and no short cut by the hull (HULL_RTOL < 0: every direction
    searched in full) gives the same t in every direction tried (among them the gimbal axes, where the
    dimples are, and directions a degree and five off them)."""
    arr = GEOMETRIES[key].array(wheels(key))
    dirs = [unit(v) for v in rng(arr.n, 3).normal(size=(12, 3))]
    for g in arr.axes.T[:2]:
        a = unit(np.cross(g, [0.3, 0.5, 0.7]))
        dirs += [g, unit(g + np.radians(1.0) * a), unit(g + np.radians(5.0) * a)]
    fast = [radial_extent(arr, d) for d in dirs]
    envelope._CACHE.clear()
    monkeypatch.setattr(envelope, "HEMISPHERE_STARTS", 16 * envelope.HEMISPHERE_STARTS)
    monkeypatch.setattr(envelope._Polar, "RADII", tuple(np.linspace(0.0, 0.45, 15)))
    monkeypatch.setattr(envelope._Polar, "ANGLES", 3 * envelope._Polar.ANGLES)
    monkeypatch.setattr(envelope, "DEDUPLICATE", 1e-12)
    monkeypatch.setattr(envelope, "HULL_RTOL", -1.0)
    dense = [radial_extent(arr, d) for d in dirs]
    assert np.max(np.abs(np.subtract(fast, dense))) < 1e-10 * np.sum(arr.w)


def test_dense_sampling_of_sigma_moved_onto_the_ray():
    """4-CMG pyramid: 20 000 random sigma, each moved onto the ray by Gauss-Newton steps on the momentum's
    two components normal to d (the smallest change of the angles, J's rows projected): the farthest of
    them is t, not beyond, to 2e-3 (along a gimbal axis, well short of the hull's 2.83; along x the two's
    common 3.1546)."""
    arr = pyramid(1.0)
    for d in (arr.axes[:, 0], np.array([1.0, 0.0, 0.0]), unit([0.2, -0.5, 0.6])):
        E = np.stack([unit(np.cross(d, [0.3, 0.5, 0.7])), np.cross(d, unit(np.cross(d, [0.3, 0.5, 0.7])))])
        sigma = rng(4, 4).uniform(-np.pi, np.pi, size=(20_000, 4))
        for _ in range(30):
            F = (arr.element_directions(sigma[:, None, :]) * arr.w).sum(axis=2) @ E.T          # (k, 2)
            JF = np.einsum("aj,kjn->kan", E, arr.torque_axes(sigma[:, None, :]) * arr.w)        # (k, 2, 4)
            A = JF @ np.swapaxes(JF, 1, 2)
            ok = np.abs(np.linalg.det(A)) > 1e-12
            step = np.zeros_like(sigma)
            step[ok] = -np.einsum("kan,ka->kn", JF[ok], np.linalg.solve(A[ok], F[ok][:, :, None])[:, :, 0])
            sigma = sigma + step
        H = (arr.element_directions(sigma[:, None, :]) * arr.w).sum(axis=2)
        on = np.linalg.norm(H @ E.T, axis=1) < 1e-12
        assert on.sum() > 15_000
        t = radial_extent(arr, d)
        assert t - 2e-3 < np.max(H[on] @ d) <= t + 1e-9


# --------------------------------------------------------------------------- where the set is convex


@pytest.mark.parametrize("key", PAIRED)
def test_paired_arrays_are_convex_so_true_is_the_hull(key):
    """A pair of units with parallel gimbal axes sums to a disc (two circles of radii a, b: the annulus
    |a - b| .. a + b, a disc for equal wheels), so the box's and the roofs' sets are sums of discs,
    convex: t equals the hull's distance in every direction (by the faces, where u lies along an axis)."""
    arr = GEOMETRIES[key].array(1.0)
    for d in [unit(v) for v in rng(arr.n, 5).normal(size=(8, 3))] + [arr.axes[:, 0], [1.0, 0, 0], [0, 0, 1.0]]:
        assert radial_extent(arr, d) == pytest.approx(hull_radial_extent(arr, d), rel=1e-8)


def saturation_crossing(arr, d):
    """The ray's crossing of the saturation surface H(u) = sum_i h_i p_i(u) (eq. 3.6, all eps_i = +1), by
    fsolve on two angles of u started at d: (t, residual)."""
    a1 = unit(np.cross(d, [0.3, 0.5, 0.7]))
    a2 = np.cross(d, a1)

    def H(x):
        u = unit(d + x[0] * a1 + x[1] * a2)
        return singular_directions(arr, u) @ arr.w

    x = fsolve(lambda x: [H(x) @ a1, H(x) @ a2], [0.0, 0.0], xtol=1e-12)
    h = H(x)
    return h @ d, np.linalg.norm(h - (h @ d) * d)


@pytest.mark.parametrize("key", ["pyramid4", "pyramid6"])
def test_the_saturation_surface_where_it_is_smooth(key):
    """Away from the gimbal axes the ray leaves the set through the thesis's saturation surface: its
    crossing (another root finder, from u = d) is t, and the hull's distance too.  In a dimple (along a
    gimbal axis) the hull's distance is larger than t."""
    arr = GEOMETRIES[key].array(1.0)
    checked = 0
    for d in [unit(v) for v in rng(arr.n, 6).normal(size=(20, 3))]:
        if np.min(np.linalg.norm(np.cross(arr.axes.T, d), axis=1)) < 0.5:
            continue                                          # within 30 deg of an axis
        ts, res = saturation_crossing(arr, d)
        if res > 1e-12:
            continue
        t = radial_extent(arr, d)
        assert t == pytest.approx(ts, rel=1e-10)
        assert t == pytest.approx(hull_radial_extent(arr, d), rel=1e-8)
        checked += 1
    assert checked >= 5
    g = arr.axes[:, 0]
    assert radial_extent(arr, g) < 0.98 * hull_radial_extent(arr, g)      # 0.892 (4 units), 0.970 (6)


# --------------------------------------------------------------------------- failed gimbals


@pytest.mark.parametrize("key", ["pyramid4", "pyramid6"])
def test_failed_gimbals_shift_the_set(key):
    """With unit 1 failed at 40 deg, the working units' set shifted by its momentum: t from the three
    (five) working units and the offset agrees with SLSQP on the same problem, the angles returned put
    offset + h on the ray, and the hull's shifted distance bounds it."""
    full = GEOMETRIES[key].array(wheels(key))
    keep = np.arange(full.n) != 0
    sub = full.subset(keep)
    sigma = np.zeros(full.n)
    sigma[0] = np.radians(40.0)
    offset = full.momentum(sigma) - sub.momentum(sigma[keep])
    for d in [unit(v) for v in rng(full.n, 7).normal(size=(2, 3))] + [unit(full.axes[:, 1])]:
        p = ray_point(sub, d, offset)
        assert np.max(np.abs(offset + sub.momentum(p.sigma) - p.t * d)) < 1e-10 * np.sum(full.w)
        assert p.t <= hull_radial_extent(sub, d, offset) * (1 + 1e-9)
        assert slsqp_extent(sub, d, offset) == pytest.approx(p.t, abs=1e-7)
        assert p.t != pytest.approx(radial_extent(sub, d), abs=1e-3)       # the offset counts


def test_cached_per_array_direction_and_offset():
    arr = pyramid(1.0)
    p = ray_point(arr, [1.0, 2.0, 3.0])
    assert ray_point(arr, [2.0, 4.0, 6.0]) is p
    assert ray_point(pyramid(1.5), [1.0, 2.0, 3.0]).t == pytest.approx(1.5 * p.t, rel=1e-10)
    assert ray_point(arr, [1.0, 2.0, 3.0], [0.1, 0.0, 0.0]) is not p


def test_a_ray_that_misses_the_set():
    """The 3-CMG pyramid with wheels 0.7, 1.15, 1.6 N.m.s holds no momentum near 0 (|h| >= 0.25 N.m.s,
    least squares from 200 starts): along this ray it holds none at all (no singular surface comes
    within 8 deg of it), and radial_extent says so."""
    arr = GEOMETRIES["pyramid3"].array(np.linspace(0.7, 1.6, 3))
    with pytest.raises(ValueError, match="meets no momentum"):
        radial_extent(arr, [0.63038313, 0.50834894, -0.58668429])


def test_planar_arm_is_refused():
    from cmgphysics.kinematics import planar_arm
    with pytest.raises(ValueError, match="3-D"):
        radial_extent(planar_arm([1.0, 1.0]), [1.0, 0.0])
