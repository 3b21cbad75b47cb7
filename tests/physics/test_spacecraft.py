"""Rigid spacecraft, Euler parameters and the Lyapunov law (thesis chapter VI)."""
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from cmgphysics import spacecraft as sc

PROPS = settings(max_examples=50, deadline=None)
seeds = st.integers(0, 2**32 - 1)


def hamilton(p, q):
    """Independent Hamilton product (scalar first) via the left-multiplication matrix."""
    p0, p1, p2, p3 = p
    L = np.array([[p0, -p1, -p2, -p3],
                  [p1, p0, -p3, p2],
                  [p2, p3, p0, -p1],
                  [p3, -p2, p1, p0]])
    return L @ np.asarray(q, dtype=float)


def random_quaternion(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def random_inertia(rng):
    """Symmetric positive definite, principal moments 5..20 kg m2 in random axes."""
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return Q @ np.diag(rng.uniform(5.0, 20.0, 3)) @ Q.T


def rotate(q, v):
    """q (x) (0, v) (x) q^*: body vector to inertial."""
    qc = np.array([q[0], -q[1], -q[2], -q[3]])
    return hamilton(hamilton(q, np.concatenate(([0.0], v))), qc)[1:]


# --------------------------------------------------------------------------- quaternions

@PROPS
@given(seed=seeds)
def test_quat_multiply_is_hamilton(seed):
    rng = np.random.default_rng(seed)
    p, q = rng.normal(size=4), rng.normal(size=4)
    np.testing.assert_allclose(sc.quat_multiply(p, q), hamilton(p, q), atol=1e-14)


@PROPS
@given(seed=seeds)
def test_quat_rate_is_half_q_times_omega(seed):
    rng = np.random.default_rng(seed)
    q, w = random_quaternion(rng), rng.normal(size=3)
    expected = 0.5 * hamilton(q, np.concatenate(([0.0], w)))
    np.testing.assert_allclose(sc.quat_rate(q, w), expected, atol=1e-15)
    # docs/theory.md's expanded form: b0_dot = -1/2 bv . w, bv_dot = 1/2 (b0 w + bv x w)
    np.testing.assert_allclose(sc.quat_rate(q, w)[0], -0.5 * q[1:] @ w, atol=1e-15)
    np.testing.assert_allclose(sc.quat_rate(q, w)[1:], 0.5 * (q[0] * w + np.cross(q[1:], w)), atol=1e-15)


@PROPS
@given(seed=seeds)
def test_rotation_matrix(seed):
    rng = np.random.default_rng(seed)
    q, v = random_quaternion(rng), rng.normal(size=3)
    R = sc.rotation_matrix(q)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_allclose(R @ v, rotate(q, v), atol=1e-14)
    # q and -q are the same attitude
    np.testing.assert_allclose(sc.rotation_matrix(-q), R, atol=1e-15)


def test_rotation_matrix_quarter_turn_about_x():
    # beta0 of the rest-to-rest maneuver: 90 deg about x; body y maps to inertial z
    R = sc.rotation_matrix(np.array([1.0, 1.0, 0.0, 0.0]) / np.sqrt(2))
    np.testing.assert_allclose(R, [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-15)


@PROPS
@given(seed=seeds)
def test_error_quaternion(seed):
    rng = np.random.default_rng(seed)
    q, qt = random_quaternion(rng), random_quaternion(rng)
    np.testing.assert_allclose(sc.error_quaternion(qt, qt), [1.0, 0.0, 0.0, 0.0], atol=1e-15)
    qe = sc.error_quaternion(q, qt)
    # the error rotation carries the target frame into the body frame: R(q) = R(qt) R(qe)
    np.testing.assert_allclose(sc.rotation_matrix(qt) @ sc.rotation_matrix(qe), sc.rotation_matrix(q), atol=1e-14)
    # principal angle = the angle of R(qe)
    angle = np.arccos(np.clip((np.trace(sc.rotation_matrix(qe)) - 1) / 2, -1, 1))
    assert sc.principal_angle(qe) == pytest.approx(angle, abs=1e-6)


@pytest.mark.parametrize("angle", [1.6e-8, 3e-12, 1e-300, 0.5, math.pi - 1e-9])
@pytest.mark.parametrize("scale", [1.0, 3.0])
def test_principal_angle_keeps_its_precision_near_zero(angle, scale):
    """An error rotation of `angle` about a skew axis, as a quaternion of norm `scale`: the angle comes
    back to a relative 1e-12 also where cos(angle / 2) rounds to 1 (acos of it would give 0)."""
    axis = np.array([1.0, 2e-3, 5e-6]) / np.linalg.norm([1.0, 2e-3, 5e-6])
    qe = scale * np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])
    assert sc.principal_angle(qe) == pytest.approx(angle, rel=1e-12, abs=0)
    assert sc.principal_angle(-qe) == pytest.approx(angle, rel=1e-12, abs=0)     # the same rotation


# --------------------------------------------------------------------------- input checks

@pytest.mark.parametrize("I, what", [
    (np.array([[10.0, 1.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 10.0]]), "symmetric"),
    (np.diag([10.0, 10.0, 0.0]), "positive definite"),
    (np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), "positive definite"),   # eigenvalues 3, -1, 1
    (np.diag([10.0, -5.0, 3.0]), "positive definite"),
    (np.diag([10.0, np.nan, 3.0]), "finite"),
    (np.eye(2), "3x3"),
])
def test_validate_inertia_rejects(I, what):
    with pytest.raises(ValueError) as info:
        sc.validate_inertia(I, name="I_spacecraft")
    assert "I_spacecraft" in str(info.value)
    assert what in str(info.value)


def test_validate_inertia_accepts_spd():
    I = random_inertia(np.random.default_rng(1))
    np.testing.assert_array_equal(sc.validate_inertia(I), I)


@pytest.mark.parametrize("q", [np.zeros(4), [np.nan, 0, 0, 1], [1, np.inf, 0, 0], [1, 0, 0]])
def test_normalize_quaternion_rejects(q):
    with pytest.raises(ValueError, match="q_initial"):
        sc.normalize_quaternion(q, "q_initial")


def test_normalize_quaternion():
    np.testing.assert_allclose(sc.normalize_quaternion([2.0, 0, 0, 0]), [1, 0, 0, 0])
    np.testing.assert_allclose(sc.normalize_quaternion([1.0, 1.0, 0, 0]), [2**-0.5, 2**-0.5, 0, 0])


# --------------------------------------------------------------------------- Lyapunov law

@PROPS
@given(seed=seeds, full_K=st.booleans(), k=st.floats(0.1, 5.0))
def test_lyapunov_derivative(seed, full_K, k):
    """Along eqs. 6.1 and 6.3b with h_dot = k bv + K omega (eq. 6.5): V_dot = -omega^T K omega."""
    rng = np.random.default_rng(seed)
    I = random_inertia(rng)
    I_inv = np.linalg.inv(I)
    q, qt = random_quaternion(rng), random_quaternion(rng)
    omega = rng.normal(size=3) * rng.uniform(0.05, 1.0)
    h = rng.normal(size=3) * 2.0            # any CMG momentum: it drops out of V_dot
    if full_K:
        A = rng.normal(size=(3, 3))
        K = A @ A.T + np.eye(3)
    else:
        K = rng.uniform(1.0, 10.0, 3)
    Kmat = K if full_K else np.diag(K)

    def flow(q, w):
        h_dot = sc.control_torque(sc.error_quaternion(q, qt), w, k, K)
        return sc.quat_rate(q, w), sc.omega_dot(I, I_inv, w, h, h_dot)

    def V(q, w):
        return sc.lyapunov(sc.error_quaternion(q, qt), w, I, k)

    qd, wd = flow(q, omega)
    eps = 1e-5
    V_dot = (V(q + eps * qd, omega + eps * wd) - V(q - eps * qd, omega - eps * wd)) / (2 * eps)
    expected = -omega @ Kmat @ omega
    assert V_dot == pytest.approx(expected, rel=1e-6)
    assert expected < 0


def test_lyapunov_function_values():
    I = np.diag([15.0, 12.0, 10.0])
    assert sc.lyapunov(np.array([1.0, 0, 0, 0]), np.zeros(3), I, k=2.0) == 0.0
    # 90 deg about x: (b0 - 1)^2 + |bv|^2 = 2 - 2 cos 45 deg
    qe = np.array([1.0, 1.0, 0, 0]) / np.sqrt(2)
    w = np.array([0.1, 0.2, -0.3])
    expected = 2.0 * (2 - np.sqrt(2)) + 0.5 * (15 * 0.01 + 12 * 0.04 + 10 * 0.09)
    assert sc.lyapunov(qe, w, I, k=2.0) == pytest.approx(expected, rel=1e-14)


# --------------------------------------------------------------------------- propagation

def inertial_momentum(q, I, w, h):
    return sc.rotation_matrix(q) @ (I @ w + h)


@PROPS
@given(seed=seeds, ramp=st.booleans())
def test_propagate_conserves_inertial_momentum(seed, ramp):
    rng = np.random.default_rng(seed)
    I = random_inertia(rng)
    I_inv = np.linalg.inv(I)
    q, w = random_quaternion(rng), rng.normal(size=3) * 0.3
    h0 = rng.normal(size=3)
    h_dot = rng.normal(size=3) * 0.5 if ramp else np.zeros(3)
    H0 = inertial_momentum(q, I, w, h0)
    dt, substeps = 0.1, 10
    q1, w1 = sc.propagate(I, I_inv, q, w, h0, h_dot, dt, substeps)
    H1 = inertial_momentum(q1, I, w1, h0 + h_dot * dt)
    # measured: worst |H1 - H0| / |H0| = 2.6e-12 over 600 seeds (RK4, 10 ms steps)
    assert np.linalg.norm(H1 - H0) <= 1e-10 * np.linalg.norm(H0)
    assert np.linalg.norm(q1) == pytest.approx(1.0, abs=1e-15)
    # and the step did something: the body turned by about |w| dt, and a ramp took I^-1 h_dot dt off
    # its rate (to first order in dt) against the same step without one
    assert np.linalg.norm(q1 - q) > 0.25 * np.linalg.norm(w) * dt
    if ramp:
        _, w_free = sc.propagate(I, I_inv, q, w, h0, np.zeros(3), dt, substeps)
        assert np.linalg.norm((w_free - w1) - I_inv @ h_dot * dt) <= 0.5 * np.linalg.norm(I_inv @ h_dot * dt)


def test_propagate_long_run_invariants():
    """100 intervals of 0.1 s: H inertial constant with a ramping h, energy with h = 0."""
    rng = np.random.default_rng(7)
    I = random_inertia(rng)
    I_inv = np.linalg.inv(I)
    q0, w0 = random_quaternion(rng), np.array([0.3, -0.5, 0.2])
    h, h_dot = np.array([0.5, -0.2, 0.1]), np.array([0.05, 0.02, -0.03])
    q, w = q0, w0
    H0 = inertial_momentum(q0, I, w0, h)
    for _ in range(100):
        q, w = sc.propagate(I, I_inv, q, w, h, h_dot, 0.1, 10)
        h = h + 0.1 * h_dot
    # measured: 1.0e-12 relative after 10 s
    assert np.linalg.norm(inertial_momentum(q, I, w, h) - H0) <= 1e-10 * np.linalg.norm(H0)

    # torque-free, no CMG momentum: kinetic energy and |I w| conserved
    q, w = q0, w0
    E0, L0 = 0.5 * w0 @ I @ w0, np.linalg.norm(I @ w0)
    for _ in range(100):
        q, w = sc.propagate(I, I_inv, q, w, np.zeros(3), np.zeros(3), 0.1, 10)
    # measured: 2.9e-15 (energy) and 1.6e-15 (|I w|) relative after 10 s
    assert 0.5 * w @ I @ w == pytest.approx(E0, rel=1e-12)
    assert np.linalg.norm(I @ w) == pytest.approx(L0, rel=1e-12)
    assert np.linalg.norm(w - w0) > 1e-3      # it tumbled (w0 is not along a principal axis)


def test_omega_dot_eq_6_3b():
    I = np.diag([15.0, 12.0, 10.0])
    w, h, hd = np.array([0.1, -0.2, 0.3]), np.array([1.0, 0.5, -0.5]), np.array([0.2, 0.1, 0.0])
    expected = np.linalg.solve(I, -np.cross(w, I @ w + h) - hd)
    np.testing.assert_allclose(sc.omega_dot(I, np.linalg.inv(I), w, h, hd), expected, rtol=1e-13)
    ext = np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(sc.omega_dot(I, np.linalg.inv(I), w, h, hd, ext),
                               expected + np.linalg.solve(I, ext), rtol=1e-13)


def test_the_spacecraft_fmu_does_not_load_the_steering_laws():
    """The Spacecraft FMU takes SpacecraftModel from cmgphysics.spacecraft, which needs no steering:
    neither its slave nor the package's __init__ loads cmgphysics.steering (issue 12)."""
    import os
    import subprocess
    import sys
    from pathlib import Path
    from support import ROOT as root
    code = "import sys, fmus.spacecraft.spacecraft_fmu; print(*sorted(m for m in sys.modules if 'cmgphysics' in m))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=root,
                       env={**os.environ, "PYTHONPATH": str(root)})
    assert r.returncode == 0, r.stderr[-2000:]
    loaded = r.stdout.split()
    assert "cmgphysics.spacecraft" in loaded and "cmgphysics.steering" not in loaded, loaded
    assert sc.SpacecraftModel.__module__ == "cmgphysics.spacecraft"


def test_a_step_whose_quaternion_overflows_is_refused_not_turned_into_a_zero_quaternion():
    # |omega| dt of order 1e300: RK4's quaternion overflows; renormalizing inf / inf (or 1 / inf) would
    # leave q = 0 (or NaN), from which every later step divides by zero
    I_inv = np.linalg.inv(np.diag([15.0, 12.0, 10.0]))
    with pytest.raises(FloatingPointError, match="quaternion overflowed"):
        sc.propagate_momentum(I_inv, [1.0, 0.0, 0.0, 0.0], [1e300, 1e300, 0.0], [0.0] * 3, [0.0] * 3, 1.0, 1)
    q, H = sc.propagate_momentum(I_inv, [1.0, 0.0, 0.0, 0.0], [1.0, 2.0, 3.0], [0.0] * 3, [0.0] * 3, 0.01, 1)
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-15) and np.all(np.isfinite(H))


# --------------------------------------------------------------------------- external torque, tracking

def test_a_body_torque_about_a_principal_axis_spins_a_body_at_rest_as_the_closed_form_says():
    """No array, the body at rest, a constant body torque tau about principal axis x: the axis stays
    fixed, so omega = tau t / I_x, the body has turned by tau t^2 / (2 I_x), and H_I = impulse = tau t x;
    the balance H_I(t) - H_I(0) - impulse is zero to rounding."""
    I = np.diag([15.0, 12.0, 10.0])
    I_inv = np.linalg.inv(I)
    tau, dt = np.array([0.3, 0.0, 0.0]), 0.01
    q, H, P = np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.zeros(3)
    qs, Hs, Ps = [q], [H], [P]
    for _ in range(1000):
        q, H, dP = sc.propagate_disturbed(I_inv, q, H, np.zeros(3), np.zeros(3), tau, dt, 2)
        P = P + dP
        qs.append(q), Hs.append(H), Ps.append(P)
    t = 10.0
    np.testing.assert_allclose(H, tau * t, rtol=1e-13)
    np.testing.assert_allclose(P, tau * t, rtol=1e-13)
    np.testing.assert_allclose(I_inv @ H, tau * t / I.diagonal(), rtol=1e-13)
    # quadratic in time: RK4 integrates it exactly, up to rounding (measured 1e-14 rad off 1 rad)
    assert sc.principal_angle(q) == pytest.approx(0.3 * t ** 2 / (2 * 15.0), rel=1e-12)
    assert q[1] > 0 and q[2] == q[3] == 0.0
    # measured: 1.9e-14 N.m.s against H = 3 N.m.s
    assert np.max(np.abs(sc.momentum_balance(np.array(qs), np.array(Hs), np.array(Ps)))) < 1e-12


@PROPS
@given(seed=seeds)
def test_with_an_external_torque_the_inertial_momentum_changes_by_its_inertial_impulse(seed):
    """A tumbling body with a ramping CMG momentum and a body-fixed torque: H_I changes (by about
    |tau| t), and H_I(t) - H_I(0) equals the impulse integrated beside it to the integrator's accuracy."""
    rng = np.random.default_rng(seed)
    I = random_inertia(rng)
    I_inv = np.linalg.inv(I)
    q, w = random_quaternion(rng), rng.normal(size=3) * 0.3
    h, h_dot, tau = rng.normal(size=3), rng.normal(size=3) * 0.05, rng.normal(size=3) * 0.1
    H, P = I @ w + h, np.zeros(3)
    qs, Hs, Ps = [q], [H], [P]
    for _ in range(40):
        q, H, dP = sc.propagate_disturbed(I_inv, q, H, h, h_dot, tau, 0.05, 10)
        h, P = h + 0.05 * h_dot, P + dP
        qs.append(q), Hs.append(H), Ps.append(P)
    r = sc.momentum_balance(np.array(qs), np.array(Hs), np.array(Ps))
    change = np.linalg.norm(sc.inertial_momentum(q, H) - sc.inertial_momentum(qs[0], Hs[0]))
    assert change > 0.05 * np.linalg.norm(tau) * 2.0          # the torque did move H_I
    # measured (100 steps): worst 2.5e-11 N.m.s, 1.9e-12 of the largest |H|, over 300 seeds
    assert np.max(np.linalg.norm(r, axis=1)) <= 1e-10 * np.max(np.linalg.norm(Hs, axis=1))


def test_a_zero_external_torque_is_the_torque_free_propagation_bit_for_bit():
    rng = np.random.default_rng(3)
    I_inv = np.linalg.inv(random_inertia(rng))
    q, H, h, hd = random_quaternion(rng), rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    q1, H1 = sc.propagate_momentum(I_inv, q, H, h, hd, 0.01, 2)
    q2, H2, P = sc.propagate_disturbed(I_inv, q, H, h, hd, np.zeros(3), 0.01, 2)
    assert np.array_equal(q1, q2) and np.array_equal(H1, H2) and np.array_equal(P, np.zeros(3))


def test_the_tracking_errors_obey_eq_6_1_with_the_rate_error():
    """A target turning at a constant rate omega_t in its own axes, q_t_dot = 1/2 q_t (x) (0, omega_t):
    the error quaternion q_t^* (x) q moves as 1/2 q_e (x) (0, omega - R(q_e)^T omega_t), which is what
    lets eqs. 6.4-6.5 take the rate error (central differences, to their accuracy)."""
    rng = np.random.default_rng(11)
    q, q_t = random_quaternion(rng), random_quaternion(rng)
    w, w_t = rng.normal(size=3) * 0.4, rng.normal(size=3) * 0.4
    eps = 1e-6

    def errors(s):
        qs = sc.normalize_quaternion(q + s * sc.quat_rate(q, w))
        qts = sc.normalize_quaternion(q_t + s * sc.quat_rate(q_t, w_t))
        return sc.error_quaternion(qs, qts)
    qe_dot = (errors(eps) - errors(-eps)) / (2 * eps)
    qe, we = sc.tracking_error(q, w, q_t, w_t)
    np.testing.assert_allclose(qe_dot, sc.quat_rate(qe, we), rtol=0, atol=1e-9)
    assert np.linalg.norm(we - w) > 0.1                       # the target's rate did count
    # a fixed target: the rate error is the body rate itself (the thesis's law), bit for bit
    for fixed in (None, np.zeros(3)):
        qe0, we0 = sc.tracking_error(q, w, q_t, fixed)
        assert np.array_equal(qe0, sc.error_quaternion(q, q_t)) and np.array_equal(we0, w)


@PROPS
@given(seed=seeds)
def test_the_rate_of_v_under_the_tracking_law_is_the_one_docs_theory_gives(seed):
    """docs/theory.md (moving targets): with dh/dt = k bv_e + K omega_e,
    V_dot = -omega_e^T K omega_e + omega_e . (tau_ext - omega x H + I (omega_e x C omega_t) - I C omega_t_dot),
    C = R(beta_e)^T; checked by central differences along the flow of body, array and target."""
    rng = np.random.default_rng(seed)
    I = random_inertia(rng)
    I_inv = np.linalg.inv(I)
    k, K = 2.0, rng.uniform(1.0, 10.0, 3)
    q, q_t = random_quaternion(rng), random_quaternion(rng)
    w, w_t, w_t_dot = (rng.normal(size=3) * 0.3 for _ in range(3))
    h, tau = rng.normal(size=3), rng.normal(size=3) * 0.1

    def V(s, flow):
        qs, ws, qts, wts = (x + s * d for x, d in zip((q, w, q_t, w_t), flow))
        qe, we = sc.tracking_error(qs, ws, qts, wts)
        return sc.lyapunov(qe, we, I, k)

    qe, we = sc.tracking_error(q, w, q_t, w_t)
    h_dot = sc.control_torque(qe, we, k, K)
    flow = (sc.quat_rate(q, w), sc.omega_dot(I, I_inv, w, h, h_dot, tau), sc.quat_rate(q_t, w_t), w_t_dot)
    eps = 1e-6
    V_dot = (V(eps, flow) - V(-eps, flow)) / (2 * eps)
    C = sc.rotation_matrix(qe).T
    H = I @ w + h
    expected = -we @ (K * we) + we @ (tau - np.cross(w, H) + I @ np.cross(we, C @ w_t) - I @ C @ w_t_dot)
    assert V_dot == pytest.approx(expected, rel=1e-6, abs=1e-9)
