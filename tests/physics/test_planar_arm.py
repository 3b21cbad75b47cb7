"""The planar n-link arm analog (thesis eqs. 2.7-2.11b) through the same kinematics, laws and analysis."""
import numpy as np
import pytest
from hypothesis import assume, given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from cmgphysics import measures
from cmgphysics.kinematics import planar_arm
from cmgphysics.singularity import classify, envelope_extent, singular_angles, singular_momenta
from cmgphysics.steering import LAWS, SteeringParams, gsr_dither, steer

PROPS = settings(max_examples=50, deadline=None)
ARM = planar_arm([1.0, 1.0, 1.0])
angles = arrays(float, 3, elements=st.floats(-np.pi, np.pi, allow_nan=False, allow_infinity=False))


def end_effector(lengths, theta):
    """x = sum L_i (cos theta_i, sin theta_i), absolute link angles (eq. 2.7)."""
    return np.array([np.sum(lengths * np.cos(theta)), np.sum(lengths * np.sin(theta))])


@PROPS
@given(theta=angles, lengths=arrays(float, 3, elements=st.floats(0.1, 3.0)))
def test_position_and_jacobian(theta, lengths):
    arm = planar_arm(lengths)
    assert (arm.dim, arm.n) == (2, 3)
    np.testing.assert_allclose(arm.momentum(theta), end_effector(lengths, theta), atol=1e-12)
    step = 1e-6
    J_fd = np.column_stack([
        (end_effector(lengths, theta + step * e) - end_effector(lengths, theta - step * e)) / (2 * step)
        for e in np.eye(3)])
    J = arm.jacobian(theta)
    assert np.linalg.norm(J - J_fd) <= 1e-7 * np.linalg.norm(J)
    # J column i = L_i (-sin theta_i, cos theta_i)
    np.testing.assert_allclose(J, lengths * np.vstack([-np.sin(theta), np.cos(theta)]), atol=1e-15)


def test_stretched_arm_is_singular_saturation():
    theta = np.zeros(3)
    J = ARM.jacobian(theta)
    assert measures.rank(J) == 1
    c = classify(ARM, theta)
    assert c.rank == 1
    assert c.kind == "saturation"
    np.testing.assert_allclose(c.u, [1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(c.h, [3.0, 0.0], atol=1e-12)
    assert c.m == pytest.approx(0.0, abs=1e-12)


def test_folded_arm_is_singular_internal():
    theta = np.array([0.0, np.pi, 0.0])
    J = ARM.jacobian(theta)
    assert measures.rank(J) == 1
    c = classify(ARM, theta)
    assert c.rank == 1
    np.testing.assert_allclose(c.h, [1.0, 0.0], atol=1e-12)
    # P = diag(u . h_i) = diag(1, -1, 1); null space of J spanned by (1,1,0), (0,1,1):
    # Q = [[0, -1], [-1, 0]] in that basis, indefinite (inertia is basis-independent)
    assert c.kind == "hyperbolic"
    assert np.prod(c.Q_eigenvalues) < 0


def test_arm_singular_surfaces():
    u = np.array([0.6, 0.8])
    pats, X = singular_momenta(ARM, u)
    assert pats.shape == (8, 3)
    for eps, x in zip(pats, X):
        theta = singular_angles(ARM, u, eps)
        assert measures.rank(ARM.jacobian(theta)) == 1
        np.testing.assert_allclose(ARM.momentum(theta), x, atol=1e-12)
        np.testing.assert_allclose(x, np.sum(eps) * u, atol=1e-12)    # links along +-u
    assert envelope_extent(ARM, u) == pytest.approx(3.0, rel=1e-12)      # the reach
    assert envelope_extent(planar_arm([1.0, 2.0, 0.5]), [1.0, 0.0]) == pytest.approx(3.5, rel=1e-12)


# hypothesis tries degenerate draws such as theta = (0, 0, 0) first; numpy's det
# warns on the exactly singular J J^T before assume() rejects the draw
@pytest.mark.filterwarnings("ignore:divide by zero encountered in det:RuntimeWarning")
@pytest.mark.parametrize("code", sorted(LAWS))
@PROPS
@given(theta=angles, v=arrays(float, 2, elements=st.floats(-0.5, 0.5)), t=st.floats(0, 10))
def test_every_law_runs_on_the_arm(code, theta, v, t):
    J = ARM.jacobian(theta)
    assume(measures.manipulability(J) > 0.3)
    res = steer(code, ARM, theta, v, t, SteeringParams())
    assert res.rate.shape == (3,)
    assert np.all(np.isfinite(res.rate)) and np.all(np.isfinite(res.rate_unlimited))
    assert np.linalg.norm(res.rate) <= 4.0 + 1e-12
    assert res.m == pytest.approx(np.sqrt(np.linalg.det(J @ J.T)), rel=1e-12)
    if LAWS[code].exact:
        assert np.linalg.norm(J @ res.rate_unlimited - v) <= 1e-9 * max(1.0, np.linalg.norm(res.rate_unlimited))
        if not res.limited:
            assert np.linalg.norm(J @ res.rate - v) <= 1e-9
    elif LAWS[code].name in ("sr_inverse", "gsr_inverse", "predictive"):
        # SR/GSR: the documented torque-error bounds (E is the 2x2 block of the dither); the predictive law's
        # null motion adds no torque to its SR rate
        p = SteeringParams()
        lam_min = np.linalg.eigvalsh(J @ J.T)[0]
        w = p.alpha0 * np.exp(-p.mu * np.linalg.det(J @ J.T))
        if LAWS[code].name == "predictive":     # its SR weight is defined on J / h: alpha h^2 on J
            h = np.mean(ARM.w)
            w = h ** 2 * p.alpha0 * np.exp(-p.mu * np.linalg.det(J @ J.T / h ** 2))
        bound = w / (lam_min + w) if LAWS[code].name != "gsr_inverse" else w * (1 + 2 * p.gsr_eps0) / (lam_min + w * (1 - 2 * p.gsr_eps0))
        assert np.linalg.norm(J @ res.rate_unlimited - v) <= bound * np.linalg.norm(v) * (1 + 1e-9) + 1e-15
    elif LAWS[code].name in ("sda", "dsea"):
        # the error lies along the weakest direction u_m alone (Valk et al. 2018, eq. 41)
        U, S, _ = np.linalg.svd(J)
        assume(S[0] - S[1] > 1e-3)
        err = v - J @ res.rate_unlimited
        assert abs(U[:, 0] @ err) <= 1e-9 * (1 + np.linalg.norm(res.rate_unlimited))
    else:
        # o-DSR: tau - J sigma_dot = lambda E (A W A^T + lambda E)^-1 tau, A = J / h (Wie 2005)
        p = SteeringParams()
        A = J / np.mean(ARM.w)
        lam = p.alpha0 * np.exp(-p.mu * np.linalg.det(A @ A.T))
        W = np.full((3, 3), lam) + np.diag(1.0 - lam * np.ones(3))
        E = np.array(gsr_dither(t, p, 2))
        np.testing.assert_allclose(v - J @ res.rate_unlimited, lam * E @ np.linalg.solve(A @ W @ A.T + lam * E, v),
                                   atol=1e-12)
