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

Arithmetic.  Everything below is plain floats (lists), the eigen-decomposition of F F^T included
(:func:`cmgphysics.linalg.symmetric_eigen`, cyclic Jacobi), in an order of operations that the FMUs'
compiled kernels (fmus/native/kernels.c) repeat, so that the law gives the same doubles on every
machine: numpy's LAPACK ``eigh`` and BLAS reductions choose their kernels by CPU.  Squares are x * x
(never x ** 2, libm's pow, which a C compiler replaces by x * x) and the sums are written out as loops or
sum(), in kernels.c's order.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from operator import mul

from . import linalg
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


#: a shifted eigenvalue of F F^T at most this leaves its direction out of the filtered inverse (a zero
#: column space: no rate acts along it)
INVERSE_FLOOR = 1e-300
#: gimbal i is anti-saturated (eq. 51) where h_i . tau < -ANTI_SATURATION_REL |tau| (beyond rounding)
ANTI_SATURATION_REL = 1e-12


def damping(s_m: float, sv_min: float, eta: float) -> float:
    """alpha = sv_min^2 exp(eta (sv_min^2 - s_m^2)), Valk et al. eq. 40 (their sigma_min)."""
    return sv_min * sv_min * math.exp(eta * (sv_min * sv_min - s_m * s_m))


def filtered_inverse(F: list, sv_min: float, eta: float) -> tuple[list, list, list]:
    """(F°, U, S): F° = F^T (F F^T + alpha u_m u_m^T)^-1 = F^T U diag(1/(s_j^2 [+ alpha])) U^T (eqs. 39-40)
    as n rows of m, with the left singular vectors U of F (U[j] = u_j) and its singular values S, largest
    first, from the eigen-decomposition of F F^T (plain floats; F a list of m rows).  An eigenvalue that
    rounds below zero counts as zero, and a direction whose shifted value is at most INVERSE_FLOOR is left
    out of the inverse."""
    d, U = linalg.symmetric_eigen(linalg.gram(F))
    m = len(d)
    ev = [max(x, 0.0) for x in d]
    S = [math.sqrt(x) for x in ev]
    shifted = list(ev)
    shifted[-1] = shifted[-1] + damping(S[-1], sv_min, eta)
    inv = [1.0 / x if x > INVERSE_FLOOR else 0.0 for x in shifted]
    P = [[0.0] * m for _ in range(m)]           # U diag(inv) U^T, summed over j in order
    for r in range(m):
        for c in range(m):
            acc = 0.0
            for j in range(m):
                acc = acc + U[j][r] * inv[j] * U[j][c]
            P[r][c] = acc
    Fo = []                                     # F^T P, summed over the rows of F in order
    for k in range(len(F[0])):
        row = []
        for c in range(m):
            acc = 0.0
            for r in range(m):
                acc = acc + F[r][k] * P[r][c]
            row.append(acc)
        Fo.append(row)
    return Fo, U, S


def tracking_defect(U, S, tau_hat, sv_acp: float, eta: float) -> float:
    """1 - delta_track = sqrt(sum_j (1 - z_j)^2 (u_j . tauhat)^2), eqs. 24-26 (0 far from singular)."""
    terms = []
    for u, s in zip(U, S):
        s2 = s * s
        kappa = sv_acp * sv_acp * math.exp(eta * (sv_acp * sv_acp - s2))     # eq. 26
        x = (1.0 - s2 / (s2 + kappa)) * sum(map(mul, u, tau_hat))        # (1 - z_j) (u_j . tauhat), eq. 25
        terms.append(x * x)
    return math.sqrt(sum(terms))


#: the 2^k sign patterns of k anti-saturated gimbals as tuples (cached: the steering's per-step path);
#: their order is Algorithm 1's (first all +1, the first gimbal the most significant, -1 for a set bit)
@functools.lru_cache(maxsize=None)
def _patterns(k: int) -> tuple:
    return tuple(map(tuple, sign_patterns(k).tolist()))


def _escape_axis(array: RotorArray, tau: list, i: int) -> tuple[list, float]:
    """(unit(tau x g_i), g_i . tau); for the planar analog (no axes) g = out of the plane.  Where tau is
    along g_i the axis is taken as zero (RA|gs_i| of eq. 47 vanishes there too)."""
    if array.axes is None:              # planar arm: tau x z = (tau_y, -tau_x), g . tau = 0
        c, g_tau = [tau[1], -tau[0]], 0.0
    else:
        g0, g1, g2 = array.axes[:, i].tolist()
        t0, t1, t2 = tau
        c, g_tau = [t1 * g2 - t2 * g1, t2 * g0 - t0 * g2, t0 * g1 - t1 * g0], t0 * g0 + t1 * g1 + t2 * g2
    size = math.sqrt(sum(x * x for x in c))
    return ([x / size for x in c] if size > 0.0 else [0.0] * len(c)), g_tau


def _torque_norm(signs, ra: list) -> float:
    """|sum_i signs_i ra_i| (eqs. 52-53), the sum over the gimbals in order."""
    out = []
    for c in range(len(ra[0])):
        acc = 0.0
        for th, r in zip(signs, ra):
            acc = acc + th * r[c]
        out.append(acc * acc)
    return math.sqrt(sum(out))


def secondary_rates(array: RotorArray, sigma, tau, U, S, h: float, memory: DseaMemory, p) -> tuple:
    """(gs, new memory): DSEA's secondary gimbal rates (eqs. 45-53, Algorithms 1-2), gs a list.

    ``p``: the law parameters (:class:`cmgphysics.steering.SteeringParams`: dsea_sv_acp, sda_eta,
    dsea_d0, dsea_tau_min, dsea_tau_max, dsea_zeta).  A memory of another length (the set of
    working gimbals changed) counts as none.
    """
    n = array.n
    tau = [float(x) for x in tau]
    tn = math.sqrt(sum(map(mul, tau, tau)))
    proj = []                                              # h_i . tau (unit h_i)
    for (_, a, b), s in zip(array._elements, sigma):
        c, sn = math.cos(s), math.sin(s)
        proj.append(sum(map(mul, tau, [x * c + y * sn for x, y in zip(a, b)])))
    anti = [i for i in range(n) if proj[i] < -ANTI_SATURATION_REL * tn]      # eq. 51
    if tn < p.dsea_tau_min or not anti:
        return [0.0] * n, DseaMemory()
    try:
        scale = p.dsea_d0 * (tn / p.dsea_tau_max) ** p.dsea_zeta / (tn ** 3 + p.dsea_tau_min ** 3)
    except OverflowError:       # a float power beyond 1.8e308 raises instead of giving inf
        raise FloatingPointError(f"DSEA's escape term (eq. 46) overflows for a torque request of "
                                 f"{tn:.3g} N.m (|tau|^3 or (|tau|/tau_max)^zeta beyond 1.8e308)") from None
    defect = tracking_defect(U, S, [x / tn for x in tau], p.dsea_sv_acp, p.sda_eta) * tn
    mag = [scale * (proj[i] * proj[i]) * defect for i in anti]     # eq. 46 (written without unit vectors)
    ra = []                                                # RA|gs_i| unit(tau x g_i), eq. 47
    for i in anti:
        axis, g_tau = _escape_axis(array, tau, i)
        k = h * scale * tn * (tn * tn - g_tau * g_tau)
        ra.append([k * x for x in axis])
    best, best_cost = 0, math.inf                          # the first minimum, as Algorithm 1
    for index, signs in enumerate(_patterns(len(anti))):
        cost = _torque_norm(signs, ra)                     # eqs. 52-53
        if index == 0 or cost < best_cost:
            best, best_cost = index, cost
    theta = list(_patterns(len(anti))[best])
    known = len(memory.theta) == n
    prev_theta = list(memory.theta) if known else [0.0] * n
    prev_gs = list(memory.gs) if known else [0.0] * n
    if [i for i in range(n) if prev_theta[i] != 0.0] == anti and \
            abs(best_cost - _torque_norm([prev_theta[i] for i in anti], ra)) < p.dsea_tau_min:
        theta = [prev_theta[i] for i in anti]              # Algorithm 2: keep the previous signs
    else:
        trial = [0.0] * n
        for th, x, i in zip(theta, mag, anti):
            trial[i] = th * x
        closer = sum((x - y) * (x - y) for x, y in zip(trial, prev_gs))   # |trial - prev_gs|^2
        away = sum((x + y) * (x + y) for x, y in zip(trial, prev_gs))     # |trial + prev_gs|^2
        if not closer < away:
            theta = [-th for th in theta]
    gs, full = [0.0] * n, [0.0] * n
    for th, x, i in zip(theta, mag, anti):
        gs[i] = th * x
        full[i] = th
    return gs, DseaMemory(tuple(full), tuple(gs))
