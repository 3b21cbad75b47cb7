"""Monolithic reference simulations of the thesis's four cases.

The steering law is evaluated inside the right-hand side and the whole state is
advanced by classical RK4 with a fixed step.  A fixed step is deliberate: near a
singularity the rate-limited pseudoinverse is non-smooth and stiff, and an
adaptive solver shrinks its step to nothing there; RK4 at 1 ms takes about a
second per 4 s case and halving the step changes the gimbal angles by less than
1e-6 rad away from the trap (see tests/physics/test_reference.py).

These runs are the truth against which the co-simulation is measured.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from . import linalg, spacecraft as sc
from .kinematics import RotorArray
from .steering import SteeringParams, resolve_law, steer


@dataclass
class Trajectory:
    """Time histories, one row per output time."""

    t: np.ndarray
    sigma: np.ndarray          #: gimbal angles (k, n), rad
    sigma_dot: np.ndarray      #: gimbal rates (k, n), rad/s
    torque_cmd: np.ndarray     #: requested h_dot (k, m), N.m
    torque_out: np.ndarray     #: delivered J sigma_dot (k, m), N.m
    h: np.ndarray              #: array momentum (k, m), N.m.s
    m: np.ndarray              #: manipulability (k,)
    det_je: np.ndarray         #: det of the law's extended Jacobian (k,)
    extra: dict = field(default_factory=dict)   #: spacecraft histories for closed loop

    def first_below(self, threshold: float) -> float | None:
        """First time m < threshold, or None."""
        idx = np.flatnonzero(self.m < threshold)
        return float(self.t[idx[0]]) if idx.size else None


def constant_torque(tau) -> Callable[[float], np.ndarray]:
    tau = np.asarray(tau, dtype=float)
    return lambda t: tau


def switching_torque(tau_before, tau_after, t_switch: float) -> Callable[[float], np.ndarray]:
    a, b = np.asarray(tau_before, dtype=float), np.asarray(tau_after, dtype=float)
    return lambda t: a if t < t_switch else b


def simulate_open_loop(array: RotorArray, law, torque: Callable[[float], np.ndarray],
                       t_end: float, dt: float = 1e-3, sigma0=None,
                       params: SteeringParams = SteeringParams(), record_every: int = 1,
                       compiled=None) -> Trajectory:
    """Steering law plus array only (thesis simulations I and II): sigma_dot = law(tau(t)).

    ``compiled``: the compiled form of these loops (fmus.kernels.ReferenceKernels), used for the laws it
    has (its ``laws``), where it gives the same numbers as the loop below; it is given the request at
    every time the loop reads it, through ``torque.at_times(times)`` when the request has that (the
    same numbers as ``torque(t)`` at each)."""
    law = resolve_law(law)
    sigma = np.zeros(array.n) if sigma0 is None else np.asarray(sigma0, dtype=float).copy()
    nsteps = int(round(t_end / dt))
    if compiled is not None and law.code in compiled.laws:
        # the request at every time the loop below reads it: t_k, t_k + dt/2 (twice) and t_k + dt
        times = [x for k in range(nsteps) for x in (k * dt, k * dt + 0.5 * dt, k * dt + dt)] + [nsteps * dt]
        many = getattr(torque, "at_times", None)       # all of them in one call, if the request can
        taus = np.asarray(many(times), dtype=float) if many is not None else \
            np.array([np.asarray(torque(x), dtype=float) for x in times])
        rows = compiled.open_loop(array, law.code, params, sigma, dt, nsteps, record_every, taus)
        if rows is not None:
            return Trajectory(**rows)

    memory = None      # a stateful law's memory, advanced once per step (as the FMU does)

    def f(t, s):
        return steer(law, array, s, torque(t), t, params, memory=memory).rate

    rows = []

    def record(t, s):
        tau = torque(t)
        h, J = array.momentum_jacobian(s.tolist())
        res = steer(law, array, s, tau, t, params, J, memory=memory)
        rows.append((t, s.copy(), res.rate, tau, np.array(linalg.matvec(J, res.rate.tolist())), np.array(h),
                     res.m, res.det_je))

    for k in range(nsteps):
        t = k * dt
        if k % record_every == 0:
            record(t, sigma)
        after = steer(law, array, sigma, torque(t), t, params, memory=memory).memory if law.stateful else None
        sigma = sc.rk4_step(f, t, sigma, dt)
        memory = after
    record(nsteps * dt, sigma)
    return _trajectory(rows)


def simulate_closed_loop(array: RotorArray, law, body: sc.SpacecraftModel, q0, omega0,
                         t_end: float, dt: float = 1e-3, sigma0=None,
                         params: SteeringParams = SteeringParams(), record_every: int = 10,
                         torque_ext: Callable[[float], np.ndarray] | None = None,
                         target: Callable[[float], tuple] | None = None, compiled=None) -> Trajectory:
    """Spacecraft, Lyapunov law, steering and array in one ODE (rest-to-rest, motion-to-rest).

    torque_ext(t): an external torque on the body, body frame (eq. 6.3b with it added); target(t): the
    target as (q_target, omega_target in target axes), for the tracking form of eq. 6.5
    (:func:`cmgphysics.spacecraft.tracking_error`); without it, body.q_target, fixed.  Both are read at
    the start of each RK4 step and held over it, as the Spacecraft FMU holds its inputs over a
    communication step.  ``compiled``: as for :func:`simulate_open_loop`, without torque_ext and target.
    """
    law = resolve_law(law)
    n = array.n
    I = body.inertia
    I_inv = np.linalg.inv(I)
    sigma = np.zeros(n) if sigma0 is None else np.asarray(sigma0, dtype=float)
    y = np.concatenate((sigma, sc.normalize_quaternion(q0, "q0"), np.asarray(omega0, dtype=float)))
    nsteps = int(round(t_end / dt))
    if compiled is not None and law.code in compiled.laws and torque_ext is None and target is None:
        rows = compiled.closed_loop(array, law.code, params, body, I_inv, y, dt, nsteps, record_every)
        if rows is not None:
            return _closed_loop_trajectory(rows, I)

    held = {"ext": None, "target": (body.q_target, None)}       # the inputs over the current step

    def hold(t):
        held["ext"] = None if torque_ext is None else np.asarray(torque_ext(t), dtype=float)
        if target is not None:
            q_t, w_t = target(t)
            held["target"] = (sc.normalize_quaternion(q_t, "q_target"), w_t)

    last = []       # (t, y, memory, parts): a step evaluates its start up to three times (record, memory, k1)

    def parts(t, y):
        if last and last[0] == t and last[2] is memory and np.array_equal(last[1], y):
            return last[3]
        s, beta, w = y[:n], y[n:n + 4], y[n + 4:]
        qe, we = sc.tracking_error(beta, w, *held["target"])
        tau = sc.control_torque(qe, we, body.k, body.K)
        h, J = array.momentum_jacobian(s.tolist())
        res = steer(law, array, s, tau, t, params, J, memory)
        hdot = np.array(linalg.matvec(J, res.rate.tolist()))
        last[:] = [t, y.copy(), memory, (s, beta, w, qe, we, tau, res, hdot, np.array(h))]
        return last[3]

    def f(t, y):
        s, beta, w, _, _, _, res, hdot, h = parts(t, y)
        bd, wd = sc.rigid_body_rhs(I, I_inv, beta, w, h, hdot, held["ext"])
        return np.concatenate((res.rate, bd, wd))

    rows = []

    def record(t, y):
        s, beta, w, qe, we, tau, res, hdot, h = parts(t, y)
        rows.append((t, s.copy(), res.rate, tau, hdot, h, res.m, res.det_je, beta.copy(), w.copy(),
                     sc.lyapunov(qe, we, I, body.k), sc.principal_angle(qe)))

    memory = None      # a stateful law's memory, advanced once per step
    for k in range(nsteps):
        t = k * dt
        hold(t)
        if k % record_every == 0:
            record(t, y)
        after = parts(t, y)[6].memory if law.stateful else None
        y = sc.rk4_step(f, t, y, dt)
        b0, b1, b2, b3 = y[n:n + 4].tolist()
        norm = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2 + b3 * b3)
        y[n:n + 4] = [b0 / norm, b1 / norm, b2 / norm, b3 / norm]
        memory = after
    hold(nsteps * dt)
    record(nsteps * dt, y)
    return _closed_loop_trajectory(dict(zip(CLOSED_LOOP_RECORDS, map(np.array, zip(*rows)))), I)


#: what the open and the closed loop record at every row: the Trajectory's fields, then the closed
#: loop's extra histories but H_inertial (computed from them, :func:`_closed_loop_trajectory`)
OPEN_LOOP_RECORDS = ("t", "sigma", "sigma_dot", "torque_cmd", "torque_out", "h", "m", "det_je")
CLOSED_LOOP_RECORDS = OPEN_LOOP_RECORDS + ("q", "omega", "V", "att_error")


def _closed_loop_trajectory(rows: dict, I) -> Trajectory:
    """The Trajectory of the closed loop's records, with the total momentum in inertial axes of each
    row, R(q) (I omega + h) (eq. 6.2 rotated by the attitude)."""
    traj = Trajectory(**{k: rows[k] for k in OPEN_LOOP_RECORDS})
    traj.extra = {k: rows[k] for k in CLOSED_LOOP_RECORDS[len(OPEN_LOOP_RECORDS):]}
    H_body = traj.extra["omega"] @ np.asarray(I, dtype=float).T + traj.h
    R = np.moveaxis(sc.rotation_matrix(traj.extra["q"].T), -1, 0)
    traj.extra["H_inertial"] = np.einsum("kij,kj->ki", R, H_body)
    return traj


def _trajectory(rows) -> Trajectory:
    cols = list(zip(*rows))
    return Trajectory(*(np.array(c) for c in cols))
