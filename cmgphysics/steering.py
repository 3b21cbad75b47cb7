"""Steering laws: gimbal rates sigma_dot from a torque request tau (thesis chapters IV-V).

Every law is a function ``law(J, tau, state) -> sigma_dot`` where ``state`` is a
:class:`SteeringState` (the array geometry, the gimbal angles, the time, the
law parameters and J J^T).  J (a list of rows), tau and sigma_dot are plain
floats: on one 3 x n Jacobian the arithmetic is cheaper than numpy's per-call
overhead (:mod:`cmgphysics.linalg`).  Every law steers any number of gimbals n except where its
registry entry says otherwise (:attr:`Law.max_redundancy`; :func:`steer` then refuses, naming the
law and the array).  :func:`steer` evaluates a law by its code
or name and applies the common gimbal-rate limit: when |sigma_dot|_2 >
rate_norm_max the whole vector is scaled down, its direction kept (thesis: 4 rad/s).

Codes (the public contract of the SteeringLaw FMU's ``law`` parameter) and their sources are
the registry :data:`LAWS`; the FMU's documentation and the README's table are generated from it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from operator import mul
from typing import Callable

import numpy as np

from . import dsea, linalg, measures
from .kinematics import RotorArray, reference_momentum


@dataclass(frozen=True)
class SteeringParams:
    """Parameters shared by the laws (SI units; defaults from docs/theory.md).

    rate_norm_max : bound on |sigma_dot|_2, rad/s (thesis: 4).
    C, p : scaled-null-motion constants of eq. 5.5.
    alpha0, mu : SR weight alpha = alpha0 exp(-mu det(J J^T)) (eq. 4.5); the GSR
        inverse uses the same pair for lambda0 and mu.
    gsr_eps0, gsr_omega, gsr_phase : GSR dither e_i = eps0 sin(omega t + phase_i).
    gradient_gain : k of the local-gradient law, rad/s per unit of grad m.
    ej_gain : k of the extended Jacobian's drift correction -k G, 1/s.
    odsr_weights : diagonal weights W_i of the o-DSR inverse (Wie 2005), one per gimbal; () = all 1.
    sda_sv_min, sda_eta : SDA/DSEA damping alpha = sv_min^2 exp(eta (sv_min^2 - s_m^2)) on the
        smallest singular value s_m of J / h (Valk et al. 2018, eq. 40).
    dsea_sv_acp, dsea_d0, dsea_tau_min, dsea_tau_max, dsea_zeta : DSEA's secondary rates (eqs.
        24-26, 46-47), scaled from the paper's h = 10 N.m.s to h = 1 N.m.s (cmgphysics.dsea).
    pred_null_rate, pred_horizon, pred_step, pred_commit_step, pred_commit_max, pred_margin,
    pred_margin_rel : the predictive law's null-motion rate, prediction horizon and step, the null-motion
        durations it tries (every pred_commit_step up to pred_commit_max) and the saving in predicted
        error it needs to move off pure tracking, pred_margin + pred_margin_rel x tracking's
        (:func:`predictive_null_motion`).

    :data:`PARAMETERS` describes each field once (unit, meaning, bound, the laws that read it); the
    SteeringLaw FMU's parameters are generated from it.
    """

    rate_norm_max: float = 4.0
    C: float = 1.0
    p: float = 1.0
    alpha0: float = 0.01
    mu: float = 10.0
    gsr_eps0: float = 0.01
    gsr_omega: float = np.pi / 2
    gsr_phase: tuple = (0.0, np.pi / 2, np.pi)
    gradient_gain: float = 1.0
    ej_gain: float = 1.0
    odsr_weights: tuple = ()
    sda_sv_min: float = 0.05     # the paper's 0.25 damps too early on this array (dsea_tuning.toml)
    sda_eta: float = 10.0
    dsea_sv_acp: float = 0.75
    dsea_d0: float = 3.0
    dsea_tau_min: float = 1e-4
    dsea_tau_max: float = 1.0
    dsea_zeta: float = 0.5
    pred_null_rate: float = 3.0
    pred_horizon: float = 2.0
    pred_step: float = 0.02
    pred_commit_step: float = 0.2
    pred_commit_max: float = 1.2
    pred_margin: float = 0.01
    pred_margin_rel: float = 0.35

    def replace(self, **changes) -> "SteeringParams":
        return replace(self, **changes)


@dataclass(frozen=True)
class Parameter:
    """One field of :class:`SteeringParams`, as the SteeringLaw FMU exposes it (same name)."""

    name: str
    unit: str
    description: str
    laws: tuple = ()        #: names of the laws that read it; () = every law
    low: float | None = None    #: lower bound, if any
    strict: bool = False        #: the value must exceed ``low`` (else it may equal it)
    per_gimbal: bool = False    #: one value per gimbal


#: Every law parameter once: the SteeringLaw FMU's parameters, their checks and documentation.
PARAMETERS: tuple[Parameter, ...] = (
    Parameter("rate_norm_max", "rad/s", "limit on |gimbal_rate_cmd|_2 (direction kept)", low=0.0, strict=True),
    Parameter("C", "1", "scaled null motion gain C (eq. 5.5)", ("scaled_null_motion",)),
    Parameter("p", "1", "scaled null motion exponent p (eq. 5.5)", ("scaled_null_motion",)),
    Parameter("alpha0", "1", "SR/GSR/o-DSR weight alpha0 (eq. 4.5): alpha = alpha0 exp(-mu det(J J^T)); "
              "SR and GSR take J in N.m.s, as the thesis does (for h_wheel other than 1 N.m.s scale alpha0 "
              "by h^2 and mu by h^-6), o-DSR takes J/h", ("sr_inverse", "gsr_inverse", "odsr"), low=0.0),
    Parameter("mu", "1", "SR/GSR/o-DSR decay mu (eq. 4.5)", ("sr_inverse", "gsr_inverse", "odsr"), low=0.0),
    Parameter("gsr_eps0", "1", "GSR/o-DSR dither amplitude eps0: e_i = eps0 sin(omega t + phase_i)",
              ("gsr_inverse", "odsr"), low=0.0),
    Parameter("gsr_omega", "rad/s", "GSR/o-DSR dither frequency omega", ("gsr_inverse", "odsr")),
    Parameter("ej_gain", "1/s", "extended Jacobian: gain k of the correction -k G that keeps G = 0",
              ("extended_jacobian",), low=0.0),
    Parameter("gradient_gain", "rad/s", "local gradient: gain k of the null motion k (I - J+ J) grad m",
              ("local_gradient",)),
    Parameter("odsr_weights", "1", "o-DSR diagonal weights W_i (Wie 2005); off-diagonal elements are lambda",
              ("odsr",), low=0.0, strict=True, per_gimbal=True),
    Parameter("sda_sv_min", "1", "SDA/DSEA: singular value of J/h at which the damping halves the "
              "output along u_m (Valk et al. 2018 eq. 40, their sigma_min; theirs is 0.25, the default 0.05 does best "
              "in docs/steering_benchmark.md)", ("sda", "dsea"), low=0.0, strict=True),
    Parameter("sda_eta", "1", "SDA/DSEA: steepness eta of the damping and tracking index (eqs. 25, 40)",
              ("sda", "dsea"), low=0.0),
    Parameter("dsea_sv_acp", "1", "DSEA: singular value of J/h below which tracking counts as impaired "
              "(eqs. 24-26, their sigma_acp)", ("dsea",), low=0.0, strict=True),
    Parameter("dsea_d0", "rad/s", "DSEA: largest secondary (escape) gimbal rate (eq. 46)", ("dsea",), low=0.0),
    Parameter("dsea_tau_min", "N.m", "DSEA: negligible request; secondary rates off below it, "
              "hysteresis band (eq. 46, Algorithm 2)", ("dsea",), low=0.0, strict=True),
    Parameter("dsea_tau_max", "N.m", "DSEA: largest request, scale of the escape rate (eq. 46); "
              "h_wheel x 1 rad/s", ("dsea",), low=0.0, strict=True),
    Parameter("dsea_zeta", "1", "DSEA: exponent of |tau|/tau_max in the escape rate (eq. 46)", ("dsea",), low=0.0),
    Parameter("pred_null_rate", "rad/s", "predictive: the null-motion rate |sigma_dot_N| of every candidate "
              "(docs/theory.md, the predictive law)", ("predictive",), low=0.0, strict=True),
    Parameter("pred_horizon", "s", "predictive: how far ahead each candidate is predicted, the request held",
              ("predictive",), low=0.0, strict=True),
    Parameter("pred_step", "s", "predictive: the prediction's Euler step (at most pred_horizon)",
              ("predictive",), low=0.0, strict=True),
    Parameter("pred_commit_step", "s", "predictive: the candidates' null motion lasts k pred_commit_step, "
              "k = 1, 2, ... up to pred_commit_max, either way along the null vector", ("predictive",),
              low=0.0, strict=True),
    Parameter("pred_commit_max", "s", "predictive: the longest null motion a candidate tries (at most "
              "pred_horizon)", ("predictive",), low=0.0, strict=True),
    Parameter("pred_margin", "s", "predictive: the predicted torque error (relative error integrated over the "
              "horizon) a candidate must save over pure tracking to be chosen, besides pred_margin_rel of "
              "tracking's own", ("predictive",), low=0.0),
    Parameter("pred_margin_rel", "1", "predictive: the fraction of pure tracking's predicted error a candidate "
              "must save besides pred_margin (keeps the choice from switching on small differences)",
              ("predictive",), low=0.0),
)


@dataclass(slots=True)
class SteeringState:
    """What a law may need besides J and tau."""

    array: RotorArray
    sigma: np.ndarray
    t: float = 0.0
    params: SteeringParams = field(default_factory=SteeringParams)
    #: set by the extended Jacobian when J_e is singular while J is not
    je_singular: bool = False
    #: det(J_e) of the law's own extended Jacobian (eq. 4.12 or 5.3b)
    det_je: float = float("nan")
    #: J J^T, computed once per call (plain floats)
    gram: list = None
    #: a stateful law's memory from the previous steering update (JSON-able), and the one it leaves
    memory: dict | None = None
    memory_next: dict | None = None


@dataclass(slots=True)
class SteeringResult:
    """Output of :func:`steer` (slots, not frozen: made once per call on the FMUs' per-step path)."""

    rate: np.ndarray        #: gimbal rates after the limit, rad/s
    rate_unlimited: np.ndarray
    limited: bool           #: the rate limit scaled the vector down
    m: float                #: manipulability sqrt(det(J J^T))
    det_je: float           #: det of the law's extended Jacobian (eq. 4.12 or 5.3b)
    je_singular: bool       #: extended Jacobian singular while J is not (law 3 only)
    memory: dict | None = None   #: a stateful law's memory for the next update (None: stateless)


# --------------------------------------------------------------------------- helpers
# The laws work on plain floats (cmgphysics.linalg): J is a list of m rows, tau and the rates are
# lists.  Law 3 with more than one null direction (an SVD basis) converts to arrays.

def pseudoinverse_solution(J, tau, M=None) -> list:
    """J+ tau = J^T (J J^T)^-1 tau (eq. 2.6); minimum-norm least squares if J J^T is singular.

    ``M``: J J^T when the caller has it already.
    """
    try:
        return linalg.tmatvec(J, linalg.solve(linalg.gram(J) if M is None else M, tau))
    except np.linalg.LinAlgError:       # J J^T exactly singular: numpy's LAPACK (its last bits vary by CPU)
        return np.linalg.lstsq(np.array(J), np.array(tau), rcond=None)[0].tolist()


def null_projector(J: np.ndarray) -> np.ndarray:
    """I - J+ J (projection onto the null space of J); numpy's LAPACK (inv, pinv), whose last bits vary by
    CPU: law 5 takes it only where J J^T is exactly singular."""
    n = J.shape[1]
    try:
        Jp = J.T @ np.linalg.inv(J @ J.T)
    except np.linalg.LinAlgError:
        Jp = np.linalg.pinv(J)
    return np.eye(n) - Jp @ J


def limit_rate(rate, rate_norm_max: float) -> tuple[list, bool]:
    """Scale rate down so that |rate|_2 <= rate_norm_max, keeping its direction."""
    norm = linalg.norm(rate)
    if not math.isfinite(norm):
        raise FloatingPointError(f"steering produced a non-finite gimbal rate {list(rate)!r}")
    if norm > rate_norm_max:
        k = rate_norm_max / norm
        return [x * k for x in rate], True
    return list(rate), False


def _shifted(M, lam: float, E=None):
    """M + lam E (E = identity by default)."""
    return [[x + lam * (E[i][j] if E is not None else float(i == j)) for j, x in enumerate(row)]
            for i, row in enumerate(M)]


# --------------------------------------------------------------------------- laws

def pseudoinverse(J, tau, state: SteeringState):
    """Moore-Penrose pseudoinverse, eq. 2.6: sigma_dot = J^T (J J^T)^-1 tau."""
    return pseudoinverse_solution(J, tau, state.gram)


def sr_weight(M, params: SteeringParams) -> float:
    """alpha = alpha0 exp(-mu det(J J^T)), eq. 4.5 (also lambda of the GSR inverse); M = J J^T."""
    return params.alpha0 * math.exp(-params.mu * linalg.det(M))


def sr_inverse(J, tau, state: SteeringState):
    """Singularity-robust inverse, eq. 4.5: J^T (J J^T + alpha I)^-1 tau.

    Torque error bound: tau - J sigma_dot = alpha (J J^T + alpha I)^-1 tau, so
    |J sigma_dot - tau| <= alpha / (lambda_min(J J^T) + alpha) |tau|.
    """
    alpha = sr_weight(state.gram, state.params)
    return linalg.tmatvec(J, linalg.solve(_shifted(state.gram, alpha), tau))


def gsr_dither(t: float, params: SteeringParams, m: int = 3) -> list:
    """Wie's dither matrix E = [[1, e3, e2], [e3, 1, e1], [e2, e1, 1]] (top-left m x m block)."""
    e1, e2, e3 = (params.gsr_eps0 * math.sin(params.gsr_omega * t + ph) for ph in params.gsr_phase)
    E = [[1.0, e3, e2], [e3, 1.0, e1], [e2, e1, 1.0]]
    return [row[:m] for row in E[:m]]


def gsr_inverse(J, tau, state: SteeringState):
    """Generalized SR inverse (Wie): J^T (J J^T + lambda E(t))^-1 tau.

    Torque error bound (Gershgorin on E): with |E| <= 1 + 2 eps0 and
    |E - I| <= 2 eps0, |J sigma_dot - tau| <= lambda (1 + 2 eps0) /
    (lambda_min(J J^T) + lambda (1 - 2 eps0)) |tau|.
    """
    lam = sr_weight(state.gram, state.params)
    E = gsr_dither(state.t, state.params, len(J))
    return linalg.tmatvec(J, linalg.solve(_shifted(state.gram, lam, E), tau))


def normalized_jacobian(J, array: RotorArray) -> tuple[list, float]:
    """(J / h_ref, h_ref), h_ref the mean wheel momentum: the dimensionless Jacobian (unit columns for
    equal wheels) on which Wie's and Valk et al.'s weights and thresholds are defined."""
    h = reference_momentum(array)
    return [[x / h for x in row] for row in J], h


def odsr_inverse(J, tau, state: SteeringState):
    """Off-diagonal singularity-robust inverse, o-DSR (Wie, JGCD 28(5), 2005; in the form of Valk,
    Berry and Vallery, JGCD 41(5), 2018, eqs. 60-63)::

        sigma_dot = (1/h) W A^T (A W A^T + lambda E(t))^-1 tau,      A = J / h (dimensionless)
        W = W_i on the diagonal, lambda in every off-diagonal element
        lambda = alpha0 exp(-mu det(A A^T)),   E(t) the dither matrix of the GSR inverse

    The off-diagonal lambda in W gives a null-space component that grows near a singularity
    (with W diagonal it is the weighted GSR inverse); W_i small makes gimbal i stiff.  The weights
    are maneuver-dependent (Valk et al. tune W = (1e-3, 0.1, 0.1, 0.1) for an x-axis request).
    Torque error: tau - J sigma_dot = lambda E (A W A^T + lambda E)^-1 tau.
    """
    A, h = normalized_jacobian(J, state.array)
    m, n = len(A), len(A[0])
    weights = state.params.odsr_weights or (1.0,) * n
    if len(weights) != n:
        raise ValueError(f"odsr_weights has {len(weights)} values for {n} gimbals")
    lam = state.params.alpha0 * math.exp(-state.params.mu * linalg.det(linalg.gram(A)))
    AW = [[sum(row[k] * (weights[k] if k == j else lam) for k in range(n)) for j in range(n)] for row in A]
    M = [[sum(map(mul, aw, a)) for a in A] for aw in AW]           # A W A^T (W symmetric)
    y = linalg.solve(_shifted(M, lam, gsr_dither(state.t, state.params, m)), tau)
    return [x / h for x in linalg.tmatvec(AW, y)]                      # W A^T y = (A W)^T y


def _manipulability_gradients(array: RotorArray, S: np.ndarray):
    """(J, J J^T, grad m) of a batch of configurations S (B, n), grad m exact as in
    measures.manipulability_gradient (m floored at 1e-12)."""
    D = array.a[None] * np.cos(S)[:, None, :] + array.b[None] * np.sin(S)[:, None, :]   # hhat (B, m, n)
    T = array.b[None] * np.cos(S)[:, None, :] - array.a[None] * np.sin(S)[:, None, :]   # t (B, m, n)
    J = T * array.w
    C = -D * array.w
    M = J @ np.swapaxes(J, 1, 2)
    adj = measures.adjugate(M)
    grad_det = 2.0 * np.einsum("bin,bij,bjn->bn", C, adj, J)
    m = np.sqrt(np.clip(np.linalg.det(M), 0.0, None))
    grad_m = grad_det / (2.0 * np.maximum(m, 1e-12))[:, None]
    return J, M, grad_m


def optimality_condition(array: RotorArray, sigma) -> np.ndarray:
    """Baillieul's G(sigma) = grad m . N (eq. 4.9), N the generalized cross product.

    ``sigma`` may be one configuration (n,) or a batch (B, n); G has shape () or (B,).  Needs one degree
    of redundancy (n = m + 1); for more, :func:`null_space_gradient` is the condition.
    """
    if np.ndim(sigma) == 1:
        return optimality_value(array, np.asarray(sigma, dtype=float).tolist())
    J, _, grad_m = _manipulability_gradients(array, np.asarray(sigma, dtype=float))
    N = measures.null_vector(J)
    return np.sum(grad_m * N, axis=-1)


def null_space_gradient(array: RotorArray, sigma) -> np.ndarray:
    """y(sigma) = (I - J+ J) grad m: the part of grad m that null motion can follow (any n).

    y = 0 is eq. 4.9's condition with a whole null-space basis N (n x (n - m)): N^T grad m = 0 says the
    same for every basis, and y is smooth where J has full rank, where a basis from the SVD is not even
    unique.  ``sigma``: (n,) or a batch (B, n); y has the same shape.
    """
    S = np.atleast_2d(np.asarray(sigma, dtype=float))
    J, M, grad_m = _manipulability_gradients(array, S)
    Jg = np.einsum("bij,bj->bi", J, grad_m)
    lam = np.einsum("bij,bj->bi", np.linalg.pinv(M), Jg)          # (J J^T)^-1 J grad m, finite at singular J
    y = grad_m - np.einsum("bji,bj->bi", J, lam)
    return y if np.ndim(sigma) == 2 else y[0]


def optimality_value(array: RotorArray, sigma: list) -> float:
    """G(sigma) of one configuration in plain floats (:func:`optimality_condition`, which batches)."""
    J = array.momentum_jacobian(sigma)[1]
    grad_m = measures.gradients_of_m(array, sigma, J, linalg.gram(J))[1]
    return sum(map(mul, grad_m, linalg.null_vector(J)))


#: the central-difference step of dG/dsigma (optimality_gradient), rad
OPTIMALITY_STEP = 1e-6


def optimality_gradient(array: RotorArray, sigma, step: float = OPTIMALITY_STEP, with_value: bool = False):
    """dG/dsigma by central differences (the last row of J_e, eq. 4.12), in plain floats (a list).

    ``with_value``: return (G(sigma), dG/dsigma).
    """
    sigma = [float(x) for x in sigma]
    grad = []
    for i, s in enumerate(sigma):
        up, down = list(sigma), list(sigma)
        up[i], down[i] = s + step, s - step
        grad.append((optimality_value(array, up) - optimality_value(array, down)) / (2.0 * step))
    return (optimality_value(array, sigma), grad) if with_value else grad


#: transversality |N . dG/dsigma| / |dG/dsigma| = |det J_e| / (m |dG/dsigma|) below which J_e counts
#: as singular: the last row of J_e is then within 0.6 deg of the row space of J.  Along simulation II
#: the law stalls at the rate limit with values near 1e-3; where it tracks the request they exceed 0.05.
JE_TRANSVERSALITY_MIN = 1e-2
#: cond(J_e) above which J_e is solved in the least-squares sense
JE_COND_MAX = 1e12
#: m / prod(w) below which J itself counts as singular
M_SINGULAR_REL = 1e-6


def extended_jacobian(J, tau, state: SteeringState):
    """Baillieul's extended Jacobian (eqs. 4.9-4.13) maximizing the manipulability m.

    Solves [J; dG/dsigma] sigma_dot = [tau; -k G]: the last row keeps the gimbals on
    the manifold G = grad m . N = 0 (a local maximum or other critical point of m
    along the null motion), with a drift correction of gain ``ej_gain``.  Where J_e
    is singular but J is not -- the extra singularities the thesis criticises --
    ``state.je_singular`` is set (see JE_TRANSVERSALITY_MIN); where J_e is numerically
    singular the minimum-norm least-squares solution is used.  Without redundancy
    (n = m) it is the plain inverse J^-1.  With n - m > 1 null directions G has n - m components and
    J_e as many extra rows (:func:`null_space_extension`, docs/theory.md section 4).
    """
    array, sigma, params = state.array, state.sigma, state.params
    n, m = len(J[0]), len(J)
    if n <= m:     # no redundancy (e.g. a failed gimbal): G is vacuous, J_e = J
        state.det_je = linalg.det(J) if n == m else 0.0
        return pseudoinverse_solution(J, tau, state.gram)
    if n > m + 1:  # several null directions: n - m rows (null_space_extension)
        return _extended_jacobian_any(np.array(J), tau, state)
    G, dG = optimality_gradient(array, sigma.tolist(), with_value=True)
    Je = [*J, dG]
    rhs = [*tau, -params.ej_gain * G]
    state.det_je, x = linalg.solve_det(Je, rhs)
    mval = math.sqrt(max(linalg.det(state.gram), 0.0))
    row = linalg.norm(dG)
    transversality = abs(state.det_je) / (mval * row) if mval * row > 0 else 0.0
    state.je_singular = transversality < JE_TRANSVERSALITY_MIN and \
        mval / math.prod(array.w.tolist()[:m]) > M_SINGULAR_REL
    sv = linalg.singular_values(Je)
    if x is None or not sv[-1] * JE_COND_MAX >= sv[0]:      # cond(J_e) > JE_COND_MAX (or NaN): LAPACK
        return np.linalg.lstsq(np.array(Je), np.array(rhs), rcond=None)[0].tolist()
    return x


def null_space_extension(array: RotorArray, sigma, J: np.ndarray, step: float = 1e-6):
    """(R, G, N): the rows that extend J for n - m > 1 null directions (eqs. 4.9-4.12 with a basis).

    N (n, k = n - m) is an orthonormal basis of the null space of J (SVD), oriented so that
    det([J; N^T]) > 0; y = :func:`null_space_gradient` and dy/dsigma by central differences (one
    batched call); R = N^T dy/dsigma (k, n) and G = N^T y (k,).  The law solves
    [J; R] sigma_dot = [tau; -k G]: the null-space part of dy/dt is -k N^T y, so |y| decays as
    exp(-k t) whatever the basis (y lies in the null space).  On the manifold y = 0 these rows span the
    same space as the derivative of N'^T grad m for any smooth basis N', so the solution is the one of
    eq. 4.13 with any basis; for n = m + 1 they are parallel to eq. 4.12's dG/dsigma.
    """
    sigma = np.asarray(sigma, dtype=float)
    n, m = J.shape[1], J.shape[0]
    d = step * np.eye(n)
    Y = null_space_gradient(array, np.vstack([sigma + d, sigma - d, sigma]))
    dY = ((Y[:n] - Y[n:2 * n]) / (2 * step)).T          # dY[j, i] = d y_j / d sigma_i
    N = np.linalg.svd(J)[2][m:].T.copy()
    if np.linalg.det(np.vstack([J, N.T])) < 0:
        N[:, 0] = -N[:, 0]
    return N.T @ dY, N.T @ Y[-1], N


def _extended_jacobian_any(J: np.ndarray, tau, state: SteeringState):
    """Law 3 for n - m > 1 (:func:`null_space_extension`); the transversality is the smallest singular
    value of R N over the largest of R (for one row it is |det J_e| / (m |dG/dsigma|), as below).  In
    numpy's LAPACK throughout (SVD, det, solve), whose last bits vary by CPU; not compiled."""
    array, params = state.array, state.params
    R, G, N = null_space_extension(array, state.sigma, J)
    Je = np.vstack([J, R])
    if not np.all(np.isfinite(Je)) or not np.all(np.isfinite(G)):
        state.det_je = float("nan")
        return [float("nan")] * J.shape[1]          # limit_rate reports it (law 3 is not robust)
    rhs = np.append(tau, -params.ej_gain * G)
    state.det_je = float(np.linalg.det(Je))          # = m det(N^T dy/dsigma N) for the oriented N
    m = measures.manipulability(J)
    row = np.linalg.svd(R, compute_uv=False)[0]
    transversality = np.linalg.svd(R @ N, compute_uv=False)[-1] / row if row > 0 else 0.0
    state.je_singular = transversality < JE_TRANSVERSALITY_MIN and \
        m / float(np.prod(array.w[: J.shape[0]])) > M_SINGULAR_REL
    if np.linalg.cond(Je) > JE_COND_MAX:
        return np.linalg.lstsq(Je, rhs, rcond=None)[0]
    return np.linalg.solve(Je, rhs)


def scaled_null_motion(J, tau, state: SteeringState):
    """The thesis's proposed law (eqs. 5.3-5.5): sigma_dot = J+ tau + psi N.

    psi = C det(J_e) |sigma_dot_MP|^p with J_e = [J; N^T] and sigma_dot_MP = J+ tau.

    Normalisation: N is the *unit* null vector (the generalized cross product
    divided by its norm).  This is the reading the thesis's own proof of eq. 5.4
    needs (J_e J_e^T = diag(J J^T, 1) holds only for N^T N = 1).  Then
    |det(J_e)| = m and |psi N| = C m |sigma_dot_MP|^p; the product det(J_e) N does
    not depend on the sign of N.  Needs at most one degree of redundancy (n = m + 1; :func:`steer`
    refuses more, docs/theory.md section 4); with none (n = m, e.g. one gimbal of four failed, or
    the 3-CMG pyramid) it is the plain inverse J^-1.
    """
    params = state.params
    rate_mp = pseudoinverse_solution(J, tau, state.gram)
    n, m = len(J[0]), len(J)
    if n <= m:     # no null space (e.g. a failed gimbal): the pseudoinverse, J^-1
        state.det_je = linalg.det(J) if n == m else 0.0
        return rate_mp
    N = linalg.null_vector(J)
    norm = linalg.norm(N)
    if norm == 0.0:
        state.det_je = 0.0
        return rate_mp
    # det([J; Nhat^T]) by expansion along the last row: (-1)^(n+1) |N| (measures.det_extended_jacobian)
    det_je = (-1.0) ** (n + 1) * norm
    state.det_je = det_je
    k = params.C * det_je * linalg.norm(rate_mp) ** params.p / norm     # psi / |N|
    return [r + k * x for r, x in zip(rate_mp, N)]


def local_gradient(J, tau, state: SteeringState):
    """Pseudoinverse plus null motion up the gradient of m: J+ tau + k (I - J+ J) grad m, the projection
    written grad m - J^T (J J^T)^-1 J grad m (plain floats; numpy's pinv where J J^T is singular)."""
    M = state.gram
    grad_m = measures.gradients_of_m(state.array, state.sigma.tolist(), J, M)[1]
    try:
        y = linalg.solve(M, linalg.matvec(J, grad_m))
    except np.linalg.LinAlgError:
        projected = (null_projector(np.array(J)) @ np.array(grad_m)).tolist()
    else:
        projected = [g - x for g, x in zip(grad_m, linalg.tmatvec(J, y))]
    k = state.params.gradient_gain
    return [r + k * x for r, x in zip(pseudoinverse_solution(J, tau, M), projected)]


def sda_inverse(J, tau, state: SteeringState):
    """Singular direction avoidance (Ford and Hall 2000; Valk et al. 2018, eqs. 39-40): only the
    smallest singular value of J / h is damped, so the torque error lies along u_m alone
    (cmgphysics.dsea; plain floats)."""
    F, h = normalized_jacobian(J, state.array)
    Fo = dsea.filtered_inverse(F, state.params.sda_sv_min, state.params.sda_eta)[0]
    return [x / h for x in linalg.matvec(Fo, tau)]


def dsea_law(J, tau, state: SteeringState):
    """Directional singularity escape and avoidance (Valk, Berry and Vallery 2018, eq. 38):
    sigma_dot = F° tau / h + (I - F° F) gs, the SDA inverse plus secondary rates gs on the
    anti-saturated gimbals whose signs keep a memory between updates (cmgphysics.dsea; plain floats)."""
    F, h = normalized_jacobian(J, state.array)
    p = state.params
    Fo, U, S = dsea.filtered_inverse(F, p.sda_sv_min, p.sda_eta)
    gs, memory = dsea.secondary_rates(state.array, state.sigma.tolist(), tau, U, S, h,
                                      dsea.DseaMemory.from_dict(state.memory), p)
    state.memory_next = memory.as_dict()
    back = linalg.matvec(Fo, linalg.matvec(F, gs))      # F° F gs
    return [x / h + g - y for x, g, y in zip(linalg.matvec(Fo, tau), gs, back)]


#: the most predicted steps one evaluation of the predictive law may take (its parameters are refused
#: beyond it, naming them): the bound on its cost per call
PREDICTION_STEPS_MAX = 20000
#: the most null-motion lengths k pred_commit_step <= pred_commit_max it may try
PREDICTION_COMMITS_MAX = 64


def prediction_steps(K: int, commits: list[int]) -> int:
    """The predicted steps of one evaluation of the predictive law, its cost: K of pure tracking, then for
    each sign the longest null motion once and, from each length's end, tracking to the horizon."""
    return K + 2 * sum(K - c for c in commits) + 2 * max(commits)


def prediction_plan(params: SteeringParams) -> tuple[int, list[int]]:
    """(K, commits): the predictive law's horizon in steps, K = round(pred_horizon / pred_step), and its
    candidates' null-motion lengths in steps, round(k pred_commit_step / pred_step) for k = 1, 2, ... while
    k pred_commit_step <= pred_commit_max (each at least 1 and at most K; equal lengths once).  ValueError
    naming the parameters where they ask for no candidate or for more than PREDICTION_STEPS_MAX steps."""
    p = params
    K = round(p.pred_horizon / p.pred_step) if p.pred_step > 0 else 0
    if not 1 <= K <= PREDICTION_STEPS_MAX:
        raise ValueError(f"pred_horizon / pred_step = {p.pred_horizon!r} / {p.pred_step!r} must give 1 to "
                         f"{PREDICTION_STEPS_MAX} prediction steps")
    commits = []
    k = 1
    while p.pred_commit_step > 0 and k * p.pred_commit_step <= p.pred_commit_max * (1 + 1e-12):
        if k > PREDICTION_COMMITS_MAX:
            raise ValueError(f"pred_commit_max / pred_commit_step = {p.pred_commit_max!r} / "
                             f"{p.pred_commit_step!r} asks for more than {PREDICTION_COMMITS_MAX} null-motion "
                             f"lengths")
        c = min(max(round(k * p.pred_commit_step / p.pred_step), 1), K)
        if c not in commits:
            commits.append(c)
        k += 1
    if not commits:
        raise ValueError(f"pred_commit_step = {p.pred_commit_step!r} s with pred_commit_max = "
                         f"{p.pred_commit_max!r} s gives no candidate null motion")
    steps = prediction_steps(K, commits)
    if steps > PREDICTION_STEPS_MAX:
        raise ValueError(f"the predictive law's parameters ask for {steps} predicted steps a call "
                         f"(pred_horizon / pred_step = {K} steps, {len(commits)} null-motion lengths up to "
                         f"pred_commit_max); at most {PREDICTION_STEPS_MAX}")
    return K, commits


def _with_null_motion(J, rate, speed: float) -> list:
    """rate + speed N / |N|, N the generalized cross product of J (eq. 5.3b); rate itself where N = 0 (a
    rank-deficient J, whose null space has no one direction)."""
    N = linalg.null_vector(J)
    nn = linalg.norm(N)
    if nn == 0.0:
        return rate
    k = speed / nn
    return [x + k * y for x, y in zip(rate, N)]


def _tracking_rate(J, tau, params: SteeringParams, array: RotorArray) -> list:
    """The predictive law's tracking rate: the SR inverse (eq. 4.5) on the dimensionless A = J / h,
    (1/h) A^T (A A^T + alpha I)^-1 tau with alpha = alpha0 exp(-mu det(A A^T)), h the mean wheel momentum
    (:func:`normalized_jacobian`): law 1's rate with its weight scaled by h^2, the same for h = 1 N.m.s."""
    A, h = normalized_jacobian(J, array)
    M = linalg.gram(A)
    return [x / h for x in linalg.tmatvec(A, linalg.solve(_shifted(M, sr_weight(M, params)), tau))]


def _predicted_step(array: RotorArray, sigma, tau, tn: float, params: SteeringParams, null_sign: float):
    """One Euler step of the predictive law's prediction: (sigma after pred_step, the relative torque error
    e = |J r - tau| / |tau| of the step), r the tracking rate (:func:`_tracking_rate`) plus null_sign
    pred_null_rate N/|N| (null_sign 0: none), limited as :func:`limit_rate` limits it."""
    J = array.momentum_jacobian(sigma)[1]
    r = _tracking_rate(J, tau, params, array)
    if null_sign != 0.0:
        r = _with_null_motion(J, r, null_sign * params.pred_null_rate)
    r = limit_rate(r, params.rate_norm_max)[0]
    e = linalg.norm([d - t for d, t in zip(linalg.matvec(J, r), tau)]) / tn
    dt = params.pred_step
    return [s + dt * x for s, x in zip(sigma, r)], e


def prediction_costs(array: RotorArray, sigma, tau, params: SteeringParams) -> list[tuple[float, int, float]]:
    """[(null_sign, commit steps, cost)] of every candidate of :func:`predictive_null_motion`, in the order
    it ranks them: pure tracking (0, 0) first, then +1 and -1 for each commit length (prediction_plan).
    cost = sum over the K predicted steps of pred_step x e, e the step's relative torque error (s)."""
    K, commits = prediction_plan(params)
    tau = [float(x) for x in tau]
    tn = linalg.norm(tau)
    dt = params.pred_step
    s, cost = list(sigma), 0.0
    for _ in range(K):
        s, e = _predicted_step(array, s, tau, tn, params, 0.0)
        cost += dt * e
    out = [(0.0, 0, cost)]
    tails = {}
    for sign in (1.0, -1.0):
        s, cost = list(sigma), 0.0
        for k in range(max(commits)):
            s, e = _predicted_step(array, s, tau, tn, params, sign)
            cost += dt * e
            if k + 1 in commits:            # this length's null motion ends: track the rest of the horizon
                ts, tc = s, cost
                for _ in range(K - k - 1):
                    ts, e = _predicted_step(array, ts, tau, tn, params, 0.0)
                    tc += dt * e
                tails[sign, k + 1] = tc
    return out + [(sign, c, tails[sign, c]) for c in commits for sign in (1.0, -1.0)]


def predictive_null_motion(J, tau, state: SteeringState):
    """Predictive null motion (this project's law; docs/theory.md, the predictive law): the SR inverse
    (eq. 4.5, on J / h: :func:`_tracking_rate`) tracks the request, plus null motion chosen by predicting the
    next pred_horizon seconds.

    The request is held over the horizon.  Candidates: pure tracking, and null motion at pred_null_rate
    along +N/|N| or -N/|N| (N the generalized cross product, eq. 5.3b) for k pred_commit_step seconds,
    then pure tracking.  Each is predicted by Euler steps of pred_step through the same rate limit, and
    costed by its relative torque error integrated over the horizon; the cheapest wins (ties: the first
    in :func:`prediction_costs`' order) if it saves more than pred_margin + pred_margin_rel c_0 over pure
    tracking's cost c_0.  The rate returned is the winner's first step: the whole search is repeated at
    the next call (receding horizon), so the law keeps no memory.  Needs at most one degree of redundancy; with none (n = m) it is the SR
    inverse.
    """
    rate = _tracking_rate(J, tau, state.params, state.array)
    n, m = len(J[0]), len(J)
    if n != m + 1 or linalg.norm(tau) == 0.0:
        return rate
    costs = prediction_costs(state.array, state.sigma.tolist(), tau, state.params)
    best = min(costs, key=lambda c: c[2])            # the first of equal costs
    p = state.params
    if not costs[0][2] - best[2] > p.pred_margin + p.pred_margin_rel * costs[0][2]:
        return rate
    return _with_null_motion(J, rate, best[0] * p.pred_null_rate)


@dataclass(frozen=True)
class Law:
    code: int
    name: str
    fn: Callable
    exact: bool             #: delivers J sigma_dot = tau exactly away from singularities
    robust: bool = False    #: finite rates at every configuration, singular ones included
    stateful: bool = False  #: keeps a memory between steering updates (SteeringResult.memory)
    reference: str = ""     #: where its equations come from
    max_redundancy: int | None = None  #: most null directions n - m it is defined for (None: any n)
    limit: str = ""         #: why it stops at max_redundancy
    check: Callable | None = None  #: check(params) raises ValueError for parameters the law cannot run with


LAWS: dict[int, Law] = {
    law.code: law for law in (
        Law(0, "pseudoinverse", pseudoinverse, True, reference="Moore-Penrose J^T (J J^T)^-1, eq. 2.6"),
        Law(1, "sr_inverse", sr_inverse, False, True, reference="Nakamura and Hanafusa, eq. 4.5"),
        Law(2, "gsr_inverse", gsr_inverse, False, True,
            reference="Wie, Bailey and Heiberg, JGCD 24(5), 2001 (generalized SR inverse with dither)"),
        Law(3, "extended_jacobian", extended_jacobian, True, reference="Baillieul, eqs. 4.9-4.13"),
        Law(4, "scaled_null_motion", scaled_null_motion, True,
            reference="Budiman 1991, eqs. 5.3-5.5 (the thesis's proposal)", max_redundancy=1,
            limit="eq. 5.5 scales the one null vector of J by det(J_e), and with several null directions "
                  "the thesis gives none to move along (docs/theory.md section 4)"),
        Law(5, "local_gradient", local_gradient, True, reference="J+ tau + k (I - J+ J) grad m"),
        Law(6, "sda", sda_inverse, False, True,
            reference="Ford and Hall, JGCD 23(4), 2000; Valk et al. 2018, eqs. 39-40"),
        Law(7, "odsr", odsr_inverse, False, True,
            reference="Wie, JGCD 28(5), 2005; Valk et al. 2018, eqs. 60-63"),
        Law(8, "dsea", dsea_law, False, True, True,
            reference="Valk, Berry and Vallery, JGCD 41(5), 2018, eqs. 24-53"),
        Law(9, "predictive", predictive_null_motion, False, True,
            reference="this project: SR inverse (eq. 4.5) plus null motion chosen by a receding-horizon "
                      "prediction (docs/theory.md)", max_redundancy=1,
            limit="its candidates move along the one null vector of J (eq. 5.3b); with several null "
                  "directions it would have to search a sphere of them", check=prediction_plan),
    )
}
LAW_NAMES: dict[str, int] = {law.name: code for code, law in LAWS.items()}


def resolve_law(law) -> Law:
    """A :class:`Law` from its code (int) or name (str); ValueError naming the choices otherwise."""
    if isinstance(law, Law):
        return law
    if isinstance(law, str) and law in LAW_NAMES:
        return LAWS[LAW_NAMES[law]]
    if isinstance(law, (int, np.integer)) and not isinstance(law, bool) and int(law) in LAWS:
        return LAWS[int(law)]
    choices = ", ".join(f"{c} {l.name}" for c, l in LAWS.items())
    raise ValueError(f"unknown steering law {law!r}; choose one of: {choices}")


def _refusal(spec: Law, array: RotorArray, n: int, m: int) -> str | None:
    if spec.max_redundancy is None or n - m <= spec.max_redundancy:
        return None
    most = "one degree" if spec.max_redundancy == 1 else f"{spec.max_redundancy} degrees"
    return (f"steering law {spec.code} {spec.name} cannot steer the {array.name}: it needs at most {most} of "
            f"redundancy (n - {m} <= {spec.max_redundancy}), and the {array.name} has n = {n} gimbals, "
            f"{n - m} null directions; {spec.limit}")


def law_refusal(law, array: RotorArray) -> str | None:
    """Why ``law`` (code, name or :class:`Law`) cannot steer ``array``, or None when it can
    (:attr:`Law.max_redundancy`); :func:`steer` raises ValueError with this text."""
    return _refusal(resolve_law(law), array, array.n, array.dim)


def steer(law, array: RotorArray, sigma, tau, t: float = 0.0,
          params: SteeringParams = SteeringParams(), J=None, memory: dict | None = None) -> SteeringResult:
    """Evaluate a steering law and apply the common rate limit.

    Parameters
    ----------
    law : int or str
        Law code or name (see :data:`LAWS`).
    array : RotorArray
        The array geometry (the flight software's model of the hardware).
    sigma : array_like, shape (n,)
        Gimbal angles, rad.
    tau : array_like, shape (m,)
        Requested output torque h_dot, N.m.
    t : float
        Time, s (used by the GSR dither).
    J : ndarray or list of rows, optional
        J(sigma), when the caller has it already.
    memory : dict, optional
        A stateful law's memory from the previous update (``SteeringResult.memory``); the caller
        keeps the one each update returns and passes it to the next (None: start afresh).

    Raises ValueError naming the law and the array when the law is not defined for the array's
    number of null directions (:func:`law_refusal`).
    """
    spec = resolve_law(law)
    sigma = np.asarray(sigma, dtype=float)
    tau = np.asarray(tau, dtype=float).tolist()
    J = array.momentum_jacobian(sigma.tolist())[1] if J is None else \
        J.tolist() if isinstance(J, np.ndarray) else J
    n, m = len(J[0]), len(J)
    if spec.max_redundancy is not None and n - m > spec.max_redundancy:
        raise ValueError(_refusal(spec, array, n, m))
    state = SteeringState(array, sigma, t, params, gram=linalg.gram(J), memory=memory)
    raw = spec.fn(J, tau, state)
    rate, limited = limit_rate(raw, params.rate_norm_max)
    if math.isnan(state.det_je):
        state.det_je = ((-1.0) ** (n + 1) * linalg.norm(linalg.null_vector(J))) if n == m + 1 else \
            linalg.det(J) if n == m else 0.0 if n < m else float("nan")
    return SteeringResult(np.array(rate), np.array(raw, dtype=float), limited,
                          math.sqrt(max(linalg.det(state.gram), 0.0)), state.det_je, state.je_singular,
                          state.memory_next)
