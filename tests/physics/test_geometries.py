"""The geometry registry (cmgphysics.kinematics.GEOMETRIES): tables of units, the parametric families
(pyramids of 3-6 units, roofs of 2 and 3 pairs), the box, and a user's own table."""
import math

import numpy as np
import pytest

from cmgphysics.kinematics import (AXIS_TOL, DEFAULT_GEOMETRY, GEOMETRIES, PYRAMID_SKEW_DEG, RotorArray, Unit,
                                   cmg_array, pyramid, table_geometry)
from cmgphysics.singularity import envelope_extent

RNG = np.random.default_rng(20240614)
PYRAMIDS = {f"pyramid{n}": n for n in range(3, 7)}


def fd_jacobian(arr, sigma, step=1e-6):
    cols = []
    for i in range(sigma.size):
        d = np.zeros_like(sigma)
        d[i] = step
        cols.append((arr.momentum(sigma + d) - arr.momentum(sigma - d)) / (2 * step))
    return np.column_stack(cols)


# --------------------------------------------------------------------------- the default stays the same

@pytest.mark.parametrize("h", [1.0, 1.15, 2.1, [1.0, 1.3, 0.7, 2.1]])
@pytest.mark.parametrize("skew", [PYRAMID_SKEW_DEG, float(np.degrees(np.arccos(3 ** -0.5))), 48.0, 90.0])
def test_pyramid4_is_bit_for_bit_the_eq_2_1_array(h, skew):
    """The table path builds exactly the floats cmg_array (eq. 2.1, the construction pyramid() used
    before geometries were tables) builds: a, b, w and the axes are equal, not merely close."""
    old = cmg_array(np.deg2rad([0.0, 90.0, 180.0, 270.0]), np.deg2rad(skew), h)
    for new in (pyramid(h, skew), GEOMETRIES["pyramid4"].array(h, skew)):
        for x, y in ((new.a, old.a), (new.b, old.b), (new.w, old.w), (new.axes, old.axes)):
            assert x.dtype == y.dtype and x.shape == y.shape
            np.testing.assert_array_equal(x, y)
        assert new.name == "4-CMG pyramid"


def test_default_geometry():
    assert DEFAULT_GEOMETRY is GEOMETRIES["pyramid4"]
    assert (DEFAULT_GEOMETRY.n, DEFAULT_GEOMETRY.skew_deg, DEFAULT_GEOMETRY.name) == (4, 54.74, "4-CMG pyramid")
    np.testing.assert_array_equal(DEFAULT_GEOMETRY.array().a, pyramid().a)


# --------------------------------------------------------------------------- every registered geometry

@pytest.mark.parametrize("key", sorted(GEOMETRIES))
def test_every_geometry_builds_a_consistent_array(key):
    geo = GEOMETRIES[key]
    assert geo.key == key and geo.name and geo.source
    h = RNG.uniform(0.5, 2.0, geo.n)
    arr = geo.array(h, geo.skew_deg)
    assert isinstance(arr, RotorArray) and arr.n == geo.n and arr.dim == 3 and arr.name == geo.name
    np.testing.assert_array_equal(arr.w, h)
    # unit gimbal and spin axes, normal to each other; b = g x a (eq. 2.2)
    np.testing.assert_allclose(np.linalg.norm(arr.axes, axis=0), 1.0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(arr.a, axis=0), 1.0, atol=1e-15)
    np.testing.assert_allclose(np.sum(arr.a * arr.axes, axis=0), 0.0, atol=1e-15)
    np.testing.assert_allclose(arr.b, np.cross(arr.axes.T, arr.a.T).T, atol=0)
    # the units the table lists are the array's columns
    for i, unit in enumerate(geo.units()):
        np.testing.assert_array_equal(arr.axes[:, i], unit.gimbal_axis)
        np.testing.assert_array_equal(arr.a[:, i], unit.spin_axis)
    # J = dh/dsigma (eq. 2.5b) and the plain-float path, at random angles
    for sigma in RNG.uniform(-np.pi, np.pi, (5, geo.n)):
        J = arr.jacobian(sigma)
        assert np.linalg.norm(J - fd_jacobian(arr, sigma)) <= 1e-8 * np.linalg.norm(J)
        hp, Jp = arr.momentum_jacobian(sigma.tolist())
        np.testing.assert_allclose(hp, arr.momentum(sigma), atol=1e-14)
        np.testing.assert_allclose(Jp, J, atol=1e-14)
    # with equal wheels sigma = 0 holds no momentum (every table is balanced)
    np.testing.assert_allclose(geo.array(1.0).momentum(np.zeros(geo.n)), 0.0, atol=1e-15)


@pytest.mark.parametrize("key", sorted(set(GEOMETRIES) - {"box"}))
def test_sigma_zero_is_not_singular(key):
    """Every table but the box starts from a full-rank J (the box: test_box_is_the_pyramid_at_90_deg)."""
    arr = GEOMETRIES[key].array()
    s = np.linalg.svd(arr.jacobian(np.zeros(arr.n)), compute_uv=False)
    assert s[-1] > 0.3


@pytest.mark.parametrize("key", sorted(GEOMETRIES))
def test_wheel_momenta_of_the_wrong_count_are_refused(key):
    geo = GEOMETRIES[key]
    with pytest.raises(ValueError, match=f"one per unit \\({geo.n} for the {geo.name}\\)"):
        geo.array([1.0] * (geo.n + 1))
    with pytest.raises(ValueError, match=r"w\[2\]"):
        geo.array([1.0, -1.0] + [1.0] * (geo.n - 2))


# --------------------------------------------------------------------------- pyramids

@pytest.mark.parametrize("key", sorted(PYRAMIDS))
def test_pyramid_closed_form(key):
    """phi_i = (i - 1) 360/n, theta = skew (eq. 2.1): g_i = (s cos phi_i, s sin phi_i, c), spin axis at
    sigma = 0 a_i = (-sin phi_i, cos phi_i, 0), at any skew angle."""
    n = PYRAMIDS[key]
    geo = GEOMETRIES[key]
    assert geo.n == n and geo.parametric and geo.skew_deg == PYRAMID_SKEW_DEG
    phi = 2 * np.pi * np.arange(n) / n
    for skew in (PYRAMID_SKEW_DEG, 30.0, 70.0, 90.0, RNG.uniform(5.0, 85.0)):
        arr = geo.array(1.0, skew)
        c, s = np.cos(np.radians(skew)), np.sin(np.radians(skew))
        np.testing.assert_allclose(arr.axes, np.array([s * np.cos(phi), s * np.sin(phi), np.full(n, c)]),
                                   atol=1e-15)
        np.testing.assert_allclose(arr.a, np.array([-np.sin(phi), np.cos(phi), np.zeros(n)]), atol=1e-15)
        # the envelope along the pyramid's axis z is n s h (every |g_i x z| = sin(skew))
        assert envelope_extent(arr, [0.0, 0.0, 1.0]) == pytest.approx(n * s, rel=1e-13)


# --------------------------------------------------------------------------- the box

def test_box_is_the_pyramid_at_90_deg():
    """The box is the 4-CMG pyramid at 90 deg skew, bit for bit: gimbal axes +-x, +-y, i.e. two pairs of
    antiparallel axes (parallel with the gimbal angle's sign reversed).  With the pyramid's zero the
    spin axes at sigma = 0 are horizontal and every torque axis is +-z: rank 1, a degenerate singular
    point, so runs on the box start elsewhere."""
    box = GEOMETRIES["box"]
    assert box.n == 4 and box.skew_deg == 90.0 and not box.parametric
    arr, ref = box.array([1.0, 1.2, 0.8, 1.1]), pyramid([1.0, 1.2, 0.8, 1.1], 90.0)
    for x, y in ((arr.a, ref.a), (arr.b, ref.b), (arr.w, ref.w), (arr.axes, ref.axes)):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_allclose(arr.axes, [[1, 0, -1, 0], [0, 1, 0, -1], [0, 0, 0, 0]], atol=1e-15)
    # unit 3 (g = -x) at -sigma is a unit on +x with spin axis -y at sigma: the same circle of momentum
    s = RNG.uniform(-np.pi, np.pi, 50)
    h3 = arr.a[:, [2]] * np.cos(-s) + arr.b[:, [2]] * np.sin(-s)
    mirror = np.array([0.0, -1.0, 0.0])[:, None] * np.cos(s) + np.cross([1.0, 0, 0], [0, -1.0, 0])[:, None] * np.sin(s)
    np.testing.assert_allclose(h3, mirror, atol=1e-15)
    J0 = arr.jacobian(np.zeros(4))
    assert np.linalg.matrix_rank(J0, tol=1e-12) == 1
    np.testing.assert_allclose(J0[:2], 0.0, atol=1e-15)
    # a fixed table: only its own skew
    assert box.skew(None) == box.skew(90.0) == 90.0
    with pytest.raises(ValueError, match="4-CMG box has no free skew angle: it is built at 90.0 deg only"):
        box.array(1.0, PYRAMID_SKEW_DEG)


def _frame(x, y):
    """The rotation taking body x, y, z to unit x, y and x cross y (x normal to y)."""
    return np.column_stack([x, y, np.cross(x, y)])


def test_box_is_the_two_pair_roof_at_45_deg_in_another_frame():
    """The 2-pair roof at 45 deg has orthogonal pairs, as the box: rotating the body frame so that the box's
    pair axes x and y go onto the roof's, every unit's circle of momentum goes onto one of the roof's,
    so the envelopes agree along every direction."""
    box, roof = GEOMETRIES["box"].array(), GEOMETRIES["roof4"].array(1.0, 45.0)
    R = _frame(roof.axes[:, 0], roof.axes[:, 2])
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-15)
    for u in RNG.normal(size=(200, 3)):
        assert envelope_extent(box, u) == pytest.approx(envelope_extent(roof, R @ u), rel=1e-13)
    # and at no other roof angle: along a pair axis only the other pair holds momentum, 2 sin(2 skew)
    # (2 for the box's orthogonal pairs)
    assert envelope_extent(box, [1.0, 0.0, 0.0]) == pytest.approx(2.0, rel=1e-14)
    other = GEOMETRIES["roof4"].array(1.0, 30.0)
    assert envelope_extent(other, other.axes[:, 0]) == pytest.approx(2 * np.sin(np.radians(60.0)), rel=1e-14)


# --------------------------------------------------------------------------- roofs

@pytest.mark.parametrize("key, pairs", [("roof4", 2), ("roof6", 3)])
def test_roof_closed_form(key, pairs):
    """Pairs of parallel gimbal axes, all normal to the ridge x, pair k at theta_k = skew (2k/(p-1) - 1)
    from +z (docs/theory.md section 1): every unit can hold momentum along x, so the envelope along the
    ridge is the sum of the wheels."""
    geo = GEOMETRIES[key]
    assert geo.n == 2 * pairs and geo.parametric and geo.skew_deg == {2: 45.0, 3: 60.0}[pairs]
    for skew in (geo.skew_deg, 20.0, 75.0):
        arr = geo.array(1.0, skew)
        G = arr.axes
        np.testing.assert_array_equal(G[:, 0::2], G[:, 1::2])                 # parallel in pairs
        np.testing.assert_allclose(G[0], 0.0, atol=0)                          # normal to the ridge
        theta = np.radians(skew) * (2 * np.arange(pairs) / (pairs - 1) - 1)
        np.testing.assert_allclose(G[:, 0::2], [np.zeros(pairs), np.sin(theta), np.cos(theta)], atol=1e-15)
        assert envelope_extent(arr, [1.0, 0.0, 0.0]) == pytest.approx(2 * pairs, rel=1e-14)
        # along y and z: sum over units of |g_i x u|
        assert envelope_extent(arr, [0.0, 1.0, 0.0]) == pytest.approx(2 * np.sum(np.abs(np.cos(theta))), rel=1e-13)
        assert envelope_extent(arr, [0.0, 0.0, 1.0]) == pytest.approx(2 * np.sum(np.abs(np.sin(theta))), rel=1e-13)


@pytest.mark.parametrize("key, skew", [("roof4", 0.0), ("roof4", 90.0), ("roof6", 0.0)])
def test_a_roof_whose_pairs_merge_is_refused(key, skew):
    """At these angles every gimbal axis is parallel (or antiparallel) to one line: J has rank 2 or less
    everywhere."""
    with pytest.raises(ValueError, match="gimbal axes are parallel"):
        GEOMETRIES[key].array(1.0, skew)


@pytest.mark.parametrize("key", sorted(GEOMETRIES))
def test_skew_must_be_finite(key):
    with pytest.raises(ValueError, match="skew angle must be finite"):
        GEOMETRIES[key].array(1.0, math.nan)


# --------------------------------------------------------------------------- a user's own table

def test_a_users_table_builds_the_array_it_lists():
    units = GEOMETRIES["pyramid4"].units()
    geo = table_geometry([(u.gimbal_axis, u.spin_axis) for u in units], name="my pyramid")
    assert geo.n == 4 and not geo.parametric and geo.skew_deg == 0.0 and geo.name == "my pyramid"
    arr, ref = geo.array([1.0, 2.0, 3.0, 4.0]), pyramid([1.0, 2.0, 3.0, 4.0])
    for x, y in ((arr.a, ref.a), (arr.b, ref.b), (arr.w, ref.w), (arr.axes, ref.axes)):
        np.testing.assert_array_equal(x, y)
    assert arr.name == "my pyramid"
    geo.array(1.0, 0.0)           # its own (absent) skew angle is accepted, as the FMUs pass one
    with pytest.raises(ValueError, match="no free skew angle"):
        geo.array(1.0, 54.74)
    # Unit objects work as well as pairs
    np.testing.assert_array_equal(table_geometry(units).array().b, pyramid().b)


GOOD = [((0.0, 0.0, 1.0), (1.0, 0.0, 0.0)), ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)), ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0))]


@pytest.mark.parametrize("unit, message", [
    (((0.0, 0.0, 2.0), (1.0, 0.0, 0.0)), r"unit 2: the gimbal axis \(0.0, 0.0, 2.0\) has length 2, not 1"),
    (((0.0, 0.0, 1.0), (0.6, 0.0, 0.0)), r"unit 2: the spin axis \(0.6, 0.0, 0.0\) has length 0.6, not 1"),
    (((0.0, 0.0, 1.0), (0.6, 0.0, 0.8)), r"unit 2: the spin axis \(0.6, 0.0, 0.8\) is not normal to the gimbal "
                                         r"axis \(0.0, 0.0, 1.0\) \(g . a = 0.8\)"),
    (((0.0, 1.0), (1.0, 0.0, 0.0)), r"unit 2: the gimbal axis must be 3 finite numbers"),
    (((0.0, 0.0, 1.0), (math.nan, 0.0, 0.0)), r"unit 2: the spin axis must be 3 finite numbers"),
    ((0.0, 0.0, 1.0), r"unit 2 must be a Unit or a pair"),
])
def test_a_users_table_is_checked_unit_by_unit(unit, message):
    with pytest.raises(ValueError, match="my array: " + message):
        table_geometry([GOOD[0], unit, GOOD[2]], name="my array")


def test_a_users_table_within_tolerance_passes_and_beyond_fails():
    c = 1.0 + 0.5 * AXIS_TOL
    table_geometry([((0.0, 0.0, c), (1.0, 0.0, 0.0))] + GOOD[1:])
    with pytest.raises(ValueError, match="unit 1: the gimbal axis"):
        table_geometry([((0.0, 0.0, 1.0 + 2 * AXIS_TOL), (1.0, 0.0, 0.0))] + GOOD[1:])


def test_a_users_table_must_reach_three_axes():
    with pytest.raises(ValueError, match="2 units cannot make torque about three axes"):
        table_geometry(GOOD[:2])
    parallel = [((0.0, 0.0, 1.0), (1.0, 0.0, 0.0)), ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0)),
                ((0.0, 0.0, 1.0), (0.0, -1.0, 0.0))]
    with pytest.raises(ValueError, match="all 3 gimbal axes are parallel"):
        table_geometry(parallel)
    assert Unit((0.0, 0.0, 1.0), (1.0, 0.0, 0.0)) == Unit(*GOOD[0])


def test_the_box_is_singular_at_zero_and_its_documented_start_is_not():
    """What the box's registry entry tells a user (its FMUs' description): rank 1 at sigma = 0; at
    (45, -45, 45, -45) deg zero momentum with m = sqrt(2) h^3."""
    from cmgphysics.measures import manipulability
    box = GEOMETRIES["box"].array(2.0)
    assert np.linalg.matrix_rank(box.jacobian(np.zeros(4)), tol=1e-9) == 1
    start = np.radians([45.0, -45.0, 45.0, -45.0])
    np.testing.assert_allclose(box.momentum(start), 0.0, atol=1e-15)
    assert manipulability(box.jacobian(start)) == pytest.approx(math.sqrt(2.0) * 2.0 ** 3, rel=1e-12)
    assert "(45, -45, 45, -45) deg" in GEOMETRIES["box"].source and "sqrt(2) h^3" in GEOMETRIES["box"].source
