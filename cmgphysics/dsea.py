"""Singular direction avoidance (SDA) and directional singularity escape and avoidance (DSEA).

Sources.  L. Valk, A. Berry and H. Vallery, "Directional singularity escape and avoidance for
single-gimbal control moment gyroscopes", JGCD 41(5), 2018, doi 10.2514/1.G003132 (equation
numbers below are that paper's); SDA after K. A. Ford and C. D. Hall, JGCD 23(4), 2000,
doi 10.2514/2.4610, in the form Valk et al. restate it (after their eq. 23).

Both work on the dimensionless Jacobian F = J / h (unit columns for equal wheels; h the mean wheel
momentum, the paper's mu) with its singular value decomposition F = U S V^T, sigma_1 >= ... >= sigma_m.

SDA (eqs. 39-40, the primary term of DSEA)::

    F° = F^T (F F^T + alpha u_m u_m^T)^-1 = V diag(1/s_1, ..., s_m/(s_m^2 + alpha)) U^T
    alpha = s0^2 exp(eta (s0^2 - s_m^2))              (eq. 40: s0 = sigma_min, no threshold)
    sigma_dot = F° tau / h

Only the smallest singular value is damped, so the torque error lies along the singular direction
u_m alone: e = alpha / (s_m^2 + alpha) (u_m . tau) u_m (eq. 41 with no secondary rate).  Ford and
Hall's own schedule for the damping was not available; alpha is Valk et al.'s eq. 40.

DSEA adds secondary gimbal rates gs that avoid, or escape from, a singularity that lies along the
request (eq. 38)::

    sigma_dot = F° tau / h + (I - F° F) gs

(I - F° F) is the null-space projector away from singularities; near one it also passes v_m, the
escape direction.  gs acts on the anti-saturated gimbals I = {i : h_i . tau < 0} (eq. 51), those
whose momentum points against the request and so could still turn towards it::

    |gs_i| = d0 (|tau|/tau_max)^zeta d_i (1 - delta_track) |tau|^3 / (|tau|^3 + tau_min^3)    (eq. 46)
    d_i = min(hhat_i . tauhat, 0)^2                                                           (eq. 35)
    1 - delta_track = sqrt(sum_j (1 - z_j)^2 (u_j . tauhat)^2),                                (eq. 24)
    z_j = s_j^2 / (s_j^2 + kappa_j),  kappa_j = s_acp^2 exp(eta (s_acp^2 - s_j^2))            (eqs. 25-26)

The signs theta_i = +-1 of gs_i (eq. 45) are the first of the 2^|I| patterns (counting k = 0, 1, ...
with bit 1 meaning -1, the first member of I the most significant bit) that minimizes the torque the
secondary rates would make at the nearest singularity aligned with the request (eqs. 47, 52-53)::

    |RA tau_s(theta)| = | h sum_{i in I} theta_i RA|gs_i| unit(tau x g_i) |,
    RA|gs_i| = d0 (|tau|/tau_max)^zeta |tau| (|tau|^2 - (g_i . tau)^2) / (|tau|^3 + tau_min^3)

with the hysteresis of Algorithm 2: the previous signs are kept while I is unchanged and the two
costs differ by less than tau_min; otherwise the new pattern or its negative, whichever is closer to
the previous gs.  This memory is the law's state (:class:`DseaMemory`), advanced once per
steering update.

Scaling.  The paper's set (sigma_acp = 0.75, sigma_min = 0.25, eta = 10, d0 = 3 rad/s, zeta = 0.5,
tau_min = 1e-3 N.m, tau_max = 10 N.m; here dsea_sv_acp, sda_sv_min, sda_eta, dsea_d0, dsea_zeta,
dsea_tau_min, dsea_tau_max) is for h = 10 N.m.s and requests up to 10 N.m.  The sigmas,
eta and zeta act on dimensionless quantities and d0 is a rate, so they stay; the two torques scale
with the request: tau_max = h x 1 rad/s and tau_min = 1e-4 tau_max, i.e. 1 N.m and 1e-4 N.m for
h = 1 N.m.s.  sda_sv_min = tau_max / (h x 4 rad/s) = 0.25 keeps the primary rates within 4 rad/s.

The default sda_sv_min is not the paper's 0.25 but 0.05: over random directions the paper's value
withholds so much torque near every singularity that DSEA meets the steering benchmark's goal in 64 %
of them, and 0.05 (the best of sweeps/dsea_tuning.toml) in 97.6 %, the best of every law measured
(docs/steering_benchmark.md); the rate limit then bounds the primary rates.  Set 0.25 to reproduce
the paper.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from .kinematics import RotorArray
from .singularity import sign_patterns


@dataclass(frozen=True)
class DseaMemory:
    """The secondary rates' signs and values of the last update (Algorithm 2's hysteresis)."""

    theta: tuple = ()       #: +-1 on the anti-saturated gimbals, 0 elsewhere; () = none active
    gs: tuple = ()          #: the secondary rates, rad/s

    def as_dict(self) -> dict:
        return {"theta": list(self.theta), "gs": list(self.gs)}

    @classmethod
    def from_dict(cls, d: dict | None) -> "DseaMemory":
        return cls(tuple(d["theta"]), tuple(d["gs"])) if d else cls()


def damping(s_m: float, sv_min: float, eta: float) -> float:
    """alpha = sv_min^2 exp(eta (sv_min^2 - s_m^2)), Valk et al. eq. 40 (their sigma_min)."""
    return sv_min ** 2 * math.exp(eta * (sv_min ** 2 - s_m ** 2))


def filtered_inverse(F: np.ndarray, sv_min: float, eta: float):
    """(F°, U, S): F° = F^T (F F^T + alpha u_m u_m^T)^-1 (eqs. 39-40), with the left singular vectors
    U of F (columns) and its singular values S, largest first, from the eigenvalues of F F^T."""
    ev, U = np.linalg.eigh(F @ F.T)
    ev, U = np.maximum(ev[::-1], 0.0), U[:, ::-1]
    S = np.sqrt(ev)
    shifted = ev.copy()
    shifted[-1] += damping(float(S[-1]), sv_min, eta)
    inv = np.divide(1.0, shifted, out=np.zeros_like(shifted), where=shifted > 1e-300)
    return F.T @ ((U * inv) @ U.T), U, S


def tracking_defect(U, S, tau_hat, sv_acp: float, eta: float) -> float:
    """1 - delta_track = sqrt(sum_j (1 - z_j)^2 (u_j . tauhat)^2), eqs. 24-26 (0 far from singular)."""
    kappa = sv_acp ** 2 * np.exp(eta * (sv_acp ** 2 - S ** 2))
    z = S ** 2 / (S ** 2 + kappa)
    return float(np.sqrt(np.sum(((1.0 - z) * (U.T @ tau_hat)) ** 2)))


#: the 2^k sign patterns of k anti-saturated gimbals (cached: the steering's per-step path); their
#: order is Algorithm 1's (first all +1, the first gimbal the most significant, -1 for a set bit)
_patterns = functools.lru_cache(maxsize=None)(sign_patterns)


def _escape_axes(array: RotorArray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unit(tau x g_i) as columns, g_i . tau); for the planar analog (no axes) g = out of the plane."""
    if array.axes is None:              # planar arm: tau x z = (tau_y, -tau_x), g . tau = 0
        d = np.array([tau[1], -tau[0]])
        return np.repeat((d / math.hypot(*d))[:, None], array.n, axis=1), np.zeros(array.n)
    g0, g1, g2 = array.axes
    t0, t1, t2 = tau
    c = np.array([t1 * g2 - t2 * g1, t2 * g0 - t0 * g2, t0 * g1 - t1 * g0])
    return c / np.sqrt((c * c).sum(axis=0)), t0 * g0 + t1 * g1 + t2 * g2


def secondary_rates(array: RotorArray, sigma, tau, U, S, h: float, memory: DseaMemory, p) -> tuple:
    """(gs, new memory): DSEA's secondary gimbal rates (eqs. 45-53, Algorithms 1-2).

    ``p``: the law parameters (:class:`cmgphysics.steering.SteeringParams`: dsea_sv_acp, sda_eta,
    dsea_d0, dsea_tau_min, dsea_tau_max, dsea_zeta).  A memory of another length (the set of
    working gimbals changed) counts as none.
    """
    n = array.n
    tau = np.asarray(tau, dtype=float)
    tn = math.sqrt(float(tau @ tau))
    hhat = array.element_directions(sigma)
    proj = tau @ hhat                                      # h_i . tau (unit h_i)
    anti = np.flatnonzero(proj < -1e-12 * tn)              # eq. 51 (beyond rounding)
    if tn < p.dsea_tau_min or anti.size == 0:
        return np.zeros(n), DseaMemory()
    try:
        scale = p.dsea_d0 * (tn / p.dsea_tau_max) ** p.dsea_zeta / (tn ** 3 + p.dsea_tau_min ** 3)
    except OverflowError:       # a float power beyond 1.8e308 raises instead of giving inf
        raise FloatingPointError(f"DSEA's escape term (eq. 46) overflows for a torque request of "
                                 f"{tn:.3g} N.m (|tau|^3 or (|tau|/tau_max)^zeta beyond 1.8e308)") from None
    defect = tracking_defect(U, S, tau / tn, p.dsea_sv_acp, p.sda_eta) * tn
    mag = scale * proj[anti] ** 2 * defect                 # eq. 46 (written without unit vectors)
    axes, g_tau = _escape_axes(array, tau)
    ra = (h * scale * tn * (tn ** 2 - g_tau[anti] ** 2)) * axes[:, anti]       # eq. 47 x the axis
    k = anti.size
    patterns = _patterns(k)
    torques = patterns @ ra.T
    costs = np.sqrt((torques * torques).sum(axis=1))       # eqs. 52-53
    best = int(np.argmin(costs))                           # the first minimum, as Algorithm 1
    theta = patterns[best]
    known = len(memory.theta) == n
    prev_theta = np.array(memory.theta) if known else np.zeros(n)
    prev_gs = np.array(memory.gs) if known else np.zeros(n)
    if np.array_equal(np.flatnonzero(prev_theta), anti) and \
            abs(costs[best] - float(np.linalg.norm(prev_theta[anti] @ ra.T))) < p.dsea_tau_min:
        theta = prev_theta[anti]                           # Algorithm 2: keep the previous signs
    else:
        trial = np.zeros(n)
        trial[anti] = theta * mag
        if not np.linalg.norm(trial - prev_gs) < np.linalg.norm(trial + prev_gs):
            theta = -theta
    gs = np.zeros(n)
    gs[anti] = theta * mag
    full = np.zeros(n)
    full[anti] = theta
    return gs, DseaMemory(tuple(full.tolist()), tuple(gs.tolist()))
