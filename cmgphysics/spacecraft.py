"""Rigid spacecraft with a CMG array and the Lyapunov feedback law (thesis chapter VI).

Euler parameters beta = (b0, b1, b2, b3), b0 the scalar part, map body to
inertial axes; their rate is beta_dot = 1/2 G(beta) omega (eq. 6.1), which is
the Hamilton product beta_dot = 1/2 beta (x) (0, omega).

Units: inertia kg.m2, rates rad/s, momentum N.m.s, torque N.m.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import linalg

# --------------------------------------------------------------------------- quaternions

def _floats(x) -> list:
    """x as a list of plain floats (the small-vector functions below compute in floats: on 3- and
    4-vectors numpy's per-call overhead costs more than the arithmetic, bench/kernels.py)."""
    return x.tolist() if isinstance(x, np.ndarray) else [float(v) for v in x]


def quat_multiply(p, q) -> np.ndarray:
    """Hamilton product p (x) q, scalar first."""
    p0, p1, p2, p3 = _floats(p)
    q0, q1, q2, q3 = _floats(q)
    return np.array([p0 * q0 - p1 * q1 - p2 * q2 - p3 * q3,
                     p0 * q1 + q0 * p1 + p2 * q3 - p3 * q2,
                     p0 * q2 + q0 * p2 + p3 * q1 - p1 * q3,
                     p0 * q3 + q0 * p3 + p1 * q2 - p2 * q1])


def quat_conjugate(q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return np.array([q[0], -q[1], -q[2], -q[3]])


def beta_dot(b0, b1, b2, b3, w0, w1, w2) -> tuple:
    """Eq. 6.1, beta_dot = 1/2 G(beta) omega with G = [[-b1, -b2, -b3], [b0, -b3, b2], [b3, b0, -b1],
    [-b2, b1, b0]], on plain floats (the integrators' inner loop) or elementwise on arrays of them."""
    return (0.5 * (-b1 * w0 - b2 * w1 - b3 * w2), 0.5 * (b0 * w0 - b3 * w1 + b2 * w2),
            0.5 * (b3 * w0 + b0 * w1 - b1 * w2), 0.5 * (-b2 * w0 + b1 * w1 + b0 * w2))


def quat_rate(beta, omega) -> np.ndarray:
    """beta_dot = 1/2 G(beta) omega, eq. 6.1."""
    return np.array(beta_dot(*_floats(beta), *_floats(omega)))


def rotation_matrix(beta) -> np.ndarray:
    """Direction cosine matrix body -> inertial of the unit quaternion beta; of K quaternions given as
    the columns of a (4, K) array, the (3, 3, K) stack."""
    b0, b1, b2, b3 = beta
    return np.array([
        [b0*b0 + b1*b1 - b2*b2 - b3*b3, 2*(b1*b2 - b0*b3), 2*(b1*b3 + b0*b2)],
        [2*(b1*b2 + b0*b3), b0*b0 - b1*b1 + b2*b2 - b3*b3, 2*(b2*b3 - b0*b1)],
        [2*(b1*b3 - b0*b2), 2*(b2*b3 + b0*b1), b0*b0 - b1*b1 - b2*b2 + b3*b3],
    ])


def normalize_quaternion(q, name: str = "q") -> np.ndarray:
    """q / |q|; ValueError naming ``name`` if q is not finite or has (near) zero norm."""
    q = np.asarray(q, dtype=float)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError(f"{name} = {q.tolist()} must be 4 finite numbers")
    norm = float(np.linalg.norm(q))
    if norm < 1e-9:
        raise ValueError(f"{name} = {q.tolist()} has norm {norm:.3g} and cannot be normalized")
    return q / norm


def error_quaternion(beta, beta_target) -> np.ndarray:
    """Attitude of the body relative to the target: beta_target^* (x) beta.

    For an inertially fixed target its rate obeys eq. 6.1 with the body rate, so
    the Lyapunov law of eq. 6.5 applies to it unchanged.  No sign flip is made
    (V stays smooth); with b0 < 0 the law takes the long way round.
    """
    t0, t1, t2, t3 = _floats(beta_target)
    return quat_multiply((t0, -t1, -t2, -t3), beta)


def principal_angle(beta_err) -> float:
    """Principal rotation angle of an error quaternion, rad, in [0, pi].

    2 atan2(|vector part|, |scalar part|): accurate to the last bits near 0, where the
    acos of the scalar part rounds every angle below about 2e-8 rad to 0.  Any norm.
    """
    b = _floats(beta_err)
    return 2.0 * math.atan2(linalg.norm(b[1:]), abs(b[0]))


# --------------------------------------------------------------------------- dynamics

def validate_inertia(I, name: str = "I") -> np.ndarray:
    """The inertia as a 3x3 array; ValueError if it is not symmetric positive definite."""
    I = np.asarray(I, dtype=float)
    if I.shape != (3, 3) or not np.all(np.isfinite(I)):
        raise ValueError(f"inertia {name} must be a finite 3x3 matrix, got {I.tolist()}")
    if not np.allclose(I, I.T, rtol=1e-9, atol=1e-12 * max(1.0, np.abs(I).max())):
        raise ValueError(f"inertia {name} = {I.tolist()} is not symmetric")
    ev = np.linalg.eigvalsh(I)
    if ev[0] <= 1e-12 * max(1.0, ev[-1]):
        raise ValueError(f"inertia {name} = {I.tolist()} is not positive definite (eigenvalues {ev.tolist()})")
    return I


@dataclass(frozen=True)
class SpacecraftModel:
    """Rigid body and Lyapunov-law gains (eqs. 6.2-6.5)."""

    inertia: np.ndarray
    k: float
    K: np.ndarray          #: rate gain, diagonal (3,) or full (3, 3)
    q_target: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))

    def __post_init__(self):
        object.__setattr__(self, "inertia", validate_inertia(self.inertia))
        object.__setattr__(self, "q_target", normalize_quaternion(self.q_target, "q_target"))


def omega_dot(I, I_inv, omega, h_cmg, h_dot_cmg, torque_ext=None) -> np.ndarray:
    """Eq. 6.3b: I omega_dot = -omega x (I omega + h_cmg) - h_dot_cmg (+ external torque)."""
    w = _floats(omega)
    Hb = [sum(a * x for a, x in zip(row, w)) + h for row, h in zip(_floats(I), _floats(h_cmg))]    # I w + h
    cross = (w[1] * Hb[2] - w[2] * Hb[1], w[2] * Hb[0] - w[0] * Hb[2], w[0] * Hb[1] - w[1] * Hb[0])
    rhs = [-c - d for c, d in zip(cross, _floats(h_dot_cmg))]
    if torque_ext is not None:
        rhs = [r + e for r, e in zip(rhs, _floats(torque_ext))]
    return np.array([sum(a * x for a, x in zip(row, rhs)) for row in _floats(I_inv)])


def body_momentum(I, omega, h_cmg) -> np.ndarray:
    """Total angular momentum H = I omega + h_cmg in body axes, eq. 6.2."""
    return I @ omega + h_cmg


def lyapunov(beta_err, omega, I, k: float = 1.0) -> float:
    """V = k[(b0 - 1)^2 + bv . bv] + 1/2 omega^T I omega, eq. 6.4 (the thesis has k = 1)."""
    b0, b1, b2, b3 = _floats(beta_err)
    w = _floats(omega)
    Iw = [sum(a * x for a, x in zip(row, w)) for row in _floats(I)]
    e0 = b0 - 1.0       # squared as e0 * e0: C compilers turn pow(x, 2.0) into x * x, which libm's pow
    #                     (Python's **) misses by an ulp for about 1 x in 1000 (fmus/native/kernels.c repeats V)
    return k * (e0 * e0 + b1 * b1 + b2 * b2 + b3 * b3) + 0.5 * sum(a * x for a, x in zip(w, Iw))


def control_torque(beta_err, omega, k: float, K) -> np.ndarray:
    """Requested CMG output torque h_dot = k bv + K omega, eq. 6.5 (V_dot = -omega^T K omega).

    For a moving target pass the rate error of :func:`tracking_error` as ``omega``."""
    K = np.asarray(K, dtype=float)
    if K.ndim == 2:
        return k * np.asarray(beta_err[1:], dtype=float) + K @ omega
    bv, w = _floats(beta_err)[1:], _floats(omega)
    return np.array([k * b + Ki * wi for b, Ki, wi in zip(bv, K.tolist(), w)])


def rigid_body_rhs(I, I_inv, beta, omega, h_cmg, h_dot_cmg, torque_ext=None):
    """(beta_dot, omega_dot) of eqs. 6.1 and 6.3b, with an external torque (body frame) if given."""
    return quat_rate(beta, omega), omega_dot(I, I_inv, omega, h_cmg, h_dot_cmg, torque_ext)


def tracking_error(beta, omega, beta_target, omega_target=None) -> tuple[np.ndarray, np.ndarray]:
    """(beta_e, omega_e): the error quaternion beta_target^* (x) beta and the rate error in body axes,
    omega_e = omega - R(beta_e)^T omega_target, omega_target the target frame's rate in its own axes.

    With these, beta_e obeys eq. 6.1 with omega_e (beta_e_dot = 1/2 beta_e (x) (0, omega_e)), so eqs.
    6.4-6.5 take (beta_e, omega_e) in place of (beta, omega).  omega_target None or zero (an inertially
    fixed target) gives omega_e = omega itself, the thesis's law.
    """
    qe = error_quaternion(beta, beta_target)
    if omega_target is None:
        return qe, np.asarray(omega, dtype=float)
    wt = _floats(omega_target)
    if not any(wt):
        return qe, np.asarray(omega, dtype=float)
    return qe, np.asarray(omega, dtype=float) - rotation_matrix(qe).T @ np.array(wt)


def inertial_momentum(beta, H_body) -> np.ndarray:
    """The total momentum in inertial axes, H_I = R(beta) H (eq. 6.2 rotated by the attitude of eq. 6.1).

    Without external torque it is constant; with one, dH_I/dt = R(beta) torque_ext
    (:func:`momentum_balance`)."""
    return rotation_matrix(_floats(beta)) @ np.asarray(H_body, dtype=float)


def momentum_balance(beta, H_body, impulse) -> np.ndarray:
    """Residual of the angular-momentum balance at each point of a run, N.m.s, inertial axes:

        r(t) = H_I(t) - H_I(0) - P(t),   H_I = R(beta) H,   P(t) = integral_0^t R(beta) torque_ext dt

    (eq. 6.2's H = I omega + h rotated to inertial axes; in body axes dH/dt = torque_ext - omega x H,
    the external-torque form of eq. 6.3b, so dH_I/dt = R(beta) torque_ext exactly).  beta (K, 4),
    H_body (K, 3), impulse P (K, 3) with P(0) = 0 (zeros without external torque: r is then the drift
    of the conserved H_I).  r is zero up to the integration error.
    """
    beta = np.atleast_2d(np.asarray(beta, dtype=float))
    H_body = np.atleast_2d(np.asarray(H_body, dtype=float))
    R = np.ascontiguousarray(np.moveaxis(rotation_matrix(beta.T), -1, 0))     # (K, 3, 3)
    H_I = np.einsum("kij,kj->ki", R, H_body)
    return H_I - H_I[0] - np.atleast_2d(np.asarray(impulse, dtype=float))


def propagate_momentum(I_inv, beta, H_body, h_cmg0, h_dot_cmg, dt: float, substeps: int):
    """Advance attitude and total momentum over dt, CMG momentum h(t) = h_cmg0 + h_dot_cmg t.

    Momentum form of eqs. 6.1-6.3b with no external torque (with one: :func:`propagate_disturbed`): the state is the body
    components of H = I omega + h_cmg, which obey dH/dt = -omega x H, and the rate
    follows from the momentum split, omega = I^-1 (H - h_cmg).  |H| is then
    conserved to the integrator's accuracy whatever h_cmg does, and the rate is
    exact for the CMG momentum it is given.  Classical RK4 with ``substeps`` equal
    steps; the quaternion is renormalized at the end.

    Written in plain floats: on 3-vectors numpy's per-call overhead costs more
    than the arithmetic (bench/kernels.py measures both forms).
    """
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = np.asarray(I_inv, dtype=float).tolist()
    g0, g1, g2 = _floats(h_cmg0)
    d0, d1, d2 = _floats(h_dot_cmg)

    def f(t, b0, b1, b2, b3, H0, H1, H2):
        u0, u1, u2 = H0 - g0 - d0 * t, H1 - g1 - d1 * t, H2 - g2 - d2 * t
        w0 = a00 * u0 + a01 * u1 + a02 * u2
        w1 = a10 * u0 + a11 * u1 + a12 * u2
        w2 = a20 * u0 + a21 * u1 + a22 * u2
        return (*beta_dot(b0, b1, b2, b3, w0, w1, w2),
                -(w1 * H2 - w2 * H1), -(w2 * H0 - w0 * H2), -(w0 * H1 - w1 * H0))            # -omega x H

    b0, b1, b2, b3 = _floats(beta)
    H0, H1, H2 = _floats(H_body)
    h = dt / substeps
    for k in range(substeps):      # the stages written out: no per-stage lists on this hot path
        t, c = k * h, 0.5 * h
        p = f(t, b0, b1, b2, b3, H0, H1, H2)
        q = f(t + c, b0 + c * p[0], b1 + c * p[1], b2 + c * p[2], b3 + c * p[3],
              H0 + c * p[4], H1 + c * p[5], H2 + c * p[6])
        r = f(t + c, b0 + c * q[0], b1 + c * q[1], b2 + c * q[2], b3 + c * q[3],
              H0 + c * q[4], H1 + c * q[5], H2 + c * q[6])
        u = f(t + h, b0 + h * r[0], b1 + h * r[1], b2 + h * r[2], b3 + h * r[3],
              H0 + h * r[4], H1 + h * r[5], H2 + h * r[6])
        g = h / 6.0
        b0 += g * (p[0] + 2.0 * q[0] + 2.0 * r[0] + u[0])
        b1 += g * (p[1] + 2.0 * q[1] + 2.0 * r[1] + u[1])
        b2 += g * (p[2] + 2.0 * q[2] + 2.0 * r[2] + u[2])
        b3 += g * (p[3] + 2.0 * q[3] + 2.0 * r[3] + u[3])
        H0 += g * (p[4] + 2.0 * q[4] + 2.0 * r[4] + u[4])
        H1 += g * (p[5] + 2.0 * q[5] + 2.0 * r[5] + u[5])
        H2 += g * (p[6] + 2.0 * q[6] + 2.0 * r[6] + u[6])
    return _renormalized((b0, b1, b2, b3), dt), np.array([H0, H1, H2])


def _renormalized(b, dt):
    """The quaternion b / |b| at the end of a step of dt; FloatingPointError if it overflowed (|omega| dt
    far too large: not a quaternion any more)."""
    n = math.sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2] + b[3] * b[3])
    if not 0.0 < n < math.inf:
        raise FloatingPointError(f"the attitude quaternion overflowed over the step (|q| = {n!r}); the body "
                                 f"rate is too large for a step of {dt!r} s")
    return np.array([b[0] / n, b[1] / n, b[2] / n, b[3] / n])


def propagate_disturbed(I_inv, beta, H_body, h_cmg0, h_dot_cmg, torque_ext, dt: float, substeps: int):
    """(beta, H, impulse) after dt: :func:`propagate_momentum` with an external torque torque_ext on the
    body (body frame, held over dt), dH/dt = torque_ext - omega x H (eq. 6.3b with the external torque),
    and the inertial angular impulse P = integral of R(beta) torque_ext dt over the interval integrated
    with it by the same RK4 stages, so that H_I(t) - H_I(0) - P(t) (:func:`momentum_balance`) measures
    the integration error alone.  A zero torque takes the torque-free path (bit for bit) and P = 0.
    """
    e = _floats(torque_ext)
    if not any(e):
        b, H = propagate_momentum(I_inv, beta, H_body, h_cmg0, h_dot_cmg, dt, substeps)
        return b, H, np.zeros(3)
    A = np.asarray(I_inv, dtype=float).tolist()
    g, d = _floats(h_cmg0), _floats(h_dot_cmg)

    def f(t, y):
        b0, b1, b2, b3, H0, H1, H2 = y[:7]
        u = (H0 - g[0] - d[0] * t, H1 - g[1] - d[1] * t, H2 - g[2] - d[2] * t)
        w0, w1, w2 = (r[0] * u[0] + r[1] * u[1] + r[2] * u[2] for r in A)
        # R(beta) e = e + 2 b0 (bv x e) + 2 bv x (bv x e), the stage quaternions unit to O(h^5)
        c0, c1, c2 = b2 * e[2] - b3 * e[1], b3 * e[0] - b1 * e[2], b1 * e[1] - b2 * e[0]
        return (*beta_dot(b0, b1, b2, b3, w0, w1, w2),
                e[0] - (w1 * H2 - w2 * H1), e[1] - (w2 * H0 - w0 * H2), e[2] - (w0 * H1 - w1 * H0),
                e[0] + 2.0 * (b0 * c0 + b2 * c2 - b3 * c1), e[1] + 2.0 * (b0 * c1 + b3 * c0 - b1 * c2),
                e[2] + 2.0 * (b0 * c2 + b1 * c1 - b2 * c0))

    y = [*_floats(beta), *_floats(H_body), 0.0, 0.0, 0.0]
    h = dt / substeps
    for k in range(substeps):
        t = k * h
        p = f(t, y)
        q = f(t + 0.5 * h, [a + 0.5 * h * b for a, b in zip(y, p)])
        r = f(t + 0.5 * h, [a + 0.5 * h * b for a, b in zip(y, q)])
        u = f(t + h, [a + h * b for a, b in zip(y, r)])
        y = [a + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4) for a, k1, k2, k3, k4 in zip(y, p, q, r, u)]
    return _renormalized(y[:4], dt), np.array(y[4:7]), np.array(y[7:])


def propagate(I, I_inv, beta, omega, h_cmg0, h_dot_cmg, dt: float, substeps: int):
    """Advance (beta, omega) over dt with the CMG torque held and h(t) = h_cmg0 + h_dot_cmg t.

    Uses :func:`propagate_momentum`; the rate returned is the one at the end of the
    interval, for h = h_cmg0 + h_dot_cmg dt.
    """
    beta, H = propagate_momentum(I_inv, beta, I @ omega + h_cmg0, h_cmg0, h_dot_cmg, dt, substeps)
    return beta, I_inv @ (H - (h_cmg0 + h_dot_cmg * dt))


def rk4_step(f, t: float, y: np.ndarray, h: float) -> np.ndarray:
    """One classical Runge-Kutta step of y' = f(t, y)."""
    k1 = f(t, y)
    k2 = f(t + 0.5 * h, y + 0.5 * h * k1)
    k3 = f(t + 0.5 * h, y + 0.5 * h * k2)
    k4 = f(t + h, y + h * k3)
    return y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
