"""Closed-loop random slews for the steering benchmark (docs/steering_benchmark.md, closed loop).

A slew is rest-to-rest from the attitude q0 = q_target (x) r(axis, angle) to q_target under the
Lyapunov law of eq. 6.5, torque request h_dot = k bv_e + K omega.  Its yardstick is the same slew
with an *ideal actuator*: the requested torque delivered exactly, whatever the momentum, h_dot =
torque request, with I omega_dot = -omega x (I omega + h) - h_dot (eq. 6.3b).

Scaling.  Multiplying I, k and K by s leaves that ideal slew's attitude and rate unchanged and
multiplies its momentum h(t) by s (every term of eqs. 6.3b and 6.5 is linear in I, k, K and h, with
h(0) = 0).  So one ideal run per (axis, angle) gives the peak momentum for every s, and s is chosen
so that the peak momentum the controller asks for is a chosen fraction (the *momentum ratio*) of
the envelope: max_t |h(t)| / rho(h(t*)), rho the envelope's distance from the origin along the
peak's direction (the largest momentum the array can hold on that ray,
:func:`cmgphysics.envelope.radial_extent`).  The attitude history, and so the ideal settling time, does not depend
on s: the array's limits are the only thing a ratio changes.

Everything is vectorized over the slews (a sweep designs all of its draws at once).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .envelope import radial_extent
from .kinematics import RotorArray
from .scoring import settling_time
from .spacecraft import beta_dot, quat_multiply


def axis_angle_quaternion(axis, angle: float) -> np.ndarray:
    """The unit quaternion (scalar first) of a rotation by ``angle`` (rad) about ``axis``."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * a])


def slew_start(q_target, axis, angle: float) -> np.ndarray:
    """q0 = q_target (x) r(axis, angle): the start whose error quaternion q_target^* (x) q0 is the
    rotation r, a slew of ``angle`` about ``axis`` (body axes) to reach q_target."""
    q = np.asarray(q_target, dtype=float)
    return quat_multiply(q / np.linalg.norm(q), axis_angle_quaternion(axis, angle))


def ideal_slews(I, k: float, K, errors0, dt: float, t_end: float):
    """Rest-to-rest slews with an ideal actuator, all at once.

    ``errors0``: (N, 4) initial error quaternions q_target^* (x) q0 (the target is inertially fixed,
    so the error quaternion obeys eq. 6.1 with the body rate).  Classical RK4 with step dt (the
    dynamics have time constants of seconds; the co-simulation records at the same dt).
    Returns (t (T,), att_error (N, T) rad, h (N, T, 3) N.m.s in body axes).
    """
    I = np.asarray(I, dtype=float)
    I_inv = np.linalg.inv(I)
    Kd = np.asarray(K, dtype=float)
    e = np.array(errors0, dtype=float)
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    n = e.shape[0]
    y = np.concatenate([e, np.zeros((n, 6))], axis=1)       # (e0..e3, omega, h)

    def f(y):
        e, w, h = y[:, :4], y[:, 4:7], y[:, 7:]
        e_dot = np.stack(beta_dot(*e.T, *w.T), axis=1)                                             # eq. 6.1
        tau = k * e[:, 1:] + Kd * w                                                                 # eq. 6.5
        w_dot = (-np.cross(w, w @ I.T + h) - tau) @ I_inv.T                                         # eq. 6.3b
        return np.concatenate([e_dot, w_dot, tau], axis=1)

    steps = int(round(t_end / dt))
    t = np.arange(steps + 1) * dt
    att = np.empty((n, steps + 1))
    hist = np.empty((n, steps + 1, 3))
    for j in range(steps + 1):
        q = y[:, :4]
        att[:, j] = 2.0 * np.arctan2(np.linalg.norm(q[:, 1:], axis=1), np.abs(q[:, 0]))   # principal_angle, per row
        hist[:, j] = y[:, 7:]
        if j == steps:
            break
        k1 = f(y)
        k2 = f(y + 0.5 * dt * k1)
        k3 = f(y + 0.5 * dt * k2)
        k4 = f(y + dt * k3)
        y = y + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        y[:, :4] /= np.linalg.norm(y[:, :4], axis=1, keepdims=True)
    return t, att, hist


@dataclass(frozen=True)
class Slew:
    """One designed slew: what the co-simulation is given, and its ideal-actuator yardstick."""

    q0: np.ndarray                     #: initial attitude
    scale: float                       #: s: I, k and K are the base's times s
    ideal_settling_time: float | None  #: s; None if the ideal slew has not settled by t_end
    peak_fraction_unscaled: float      #: the ideal peak momentum over the envelope at s = 1


def design_slews(array: RotorArray, I, k: float, K, q_target, axes, angles, ratios, dt: float, t_end: float,
                 band_rad: float | None = None) -> list[Slew]:
    """The slews of the given axes, angles (rad) and momentum ratios on the base spacecraft (I, k, K).

    For each, s = ratio / (peak fraction at s = 1) (module docstring); the ideal settling time is
    :func:`cmgphysics.scoring.settling_time` of the ideal run, sampled at dt like the co-simulation.
    """
    errors0 = np.array([axis_angle_quaternion(a, x) for a, x in zip(axes, angles)])
    t, att, h = ideal_slews(I, k, K, errors0, dt, t_end)
    out = []
    for a, x, ratio, att_i, h_i in zip(axes, angles, ratios, att, h):
        hn = np.linalg.norm(h_i, axis=1)
        j = int(np.argmax(hn))
        frac = float(hn[j] / radial_extent(array, h_i[j]))
        out.append(Slew(slew_start(q_target, a, x), float(ratio) / frac, settling_time(t, att_i, band_rad), frac))
    return out
