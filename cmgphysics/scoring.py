"""What a run of a CMG array is scored on (docs/steering_benchmark.md), from its trajectory as arrays.

The trajectory: communication times t (K,), gimbal angles sigma (K, n), the requested output torque
(K, 3), the torque the array delivered (K, 3), the array momentum h (K, 3), the array's RotorArray
(the hardware) and optionally the failed-gimbal masks (K, n) (a failed gimbal holds its angle).
The thresholds are those of :mod:`cmgphysics.thresholds`.

* **Scale-free manipulability** m_rel = m / h_ref^3, m = sqrt(det(J J^T)) (eq. 4.3) of the working
  gimbals' Jacobian (eq. 2.5b), h_ref the mean wheel momentum of the array (all its units).  m scales
  with the wheel momentum cubed; m_rel does not, and equals m for h_wheel = 1 N.m.s.
* **Singular encounters**: maximal runs of consecutive points with m_rel < SINGULAR_M_REL.  Each has
  its start time, duration (from its first point to the first point after it, or to the end of the
  run), min m_rel, and the class of the configuration at its minimum (:func:`classify_near_singular`):
  ``saturation`` if u . h >= INTERNAL_FRACTION x the envelope's extent along u (u the singular
  direction, u . h >= 0), else ``elliptic``, ``hyperbolic`` or ``degenerate`` by the null-motion test
  of eq. 3.7; ``escaped`` if m_rel rose above the threshold again before the end of the run.
* **Torque error** e = |delivered - requested| / |requested| at the points before the first saturation
  encounter (the whole run without one), skipping points with |requested| <= REQUEST_FLOOR x the
  largest: its RMS and peak over those points, and the time with e > TORQUE_LOST (the sum of the
  steps ending at such points).
* **Envelope reached**: reach = (h . r) / rho(r), r the unit request, rho(r) the distance from the
  origin to the envelope along r: the largest momentum the array can hold on that ray
  (:func:`cmgphysics.envelope.radial_extent`, once per distinct request direction), below the
  convex hull's distance in the dimples round the gimbal axes.  ``envelope_reached`` = the largest reach before the torque was lost
  for good (e > TORQUE_LOST at every point from some point to the end of the run; if it never is,
  over the whole run); ``t_reach`` = the first time reach >= GOAL_REACH.
* **The goal** (the benchmark's): t_reach <= GOAL_T_REACH with e > TORQUE_LOST for at most GOAL_T_ERR on the
  way there (the steps ending at or before t_reach): the error budget covers the torque delivered
  until 95 % of the envelope is reached; the approach to the envelope after it counts in the torque
  error until saturation (``time_err_gt``) only.  For a request that varies
  continuously (closed loop, more than MAX_REACH_DIRECTIONS directions) reach is not computed.
* **A switching request** (:func:`switching_score`): a piecewise-constant request, split into its
  segments k = 1..S, the maximal runs of consecutive points with the same request.  Segment k starts at
  its first point a_k (where the request first appears) and ends at e_k = a_{k+1}, the first point of
  the next segment (the momentum there is the one the request of segment k left; the last segment ends
  at the run's last point); r_k is its unit request, rho(r_k) the envelope's distance from the origin
  along r_k (radial_extent, as for reach).  Per segment:

  - err_time_k = sum over the steps ending at the points j of segment k with e_j > TORQUE_LOST, j
    before the first saturation encounter that starts in segment k and not inside a saturation
    encounter (one that began in an earlier segment): each segment has its own saturation cut, so a
    saturation reached in one segment excuses the rest of that segment, and the next one only until
    the array leaves it (for the first segment, the constant request's time_err_gt);
  - reach_k = (h(e_k) . r_k) / rho(r_k): the momentum at the segment's end along its request over
    the largest momentum the array holds on that ray from the origin: the constant benchmark's
    reach, judged where the segment ends;
  - ideal_k = (h(a_k) . r_k + min(|request_k| (t(e_k) - t(a_k)), d_k)) / rho(r_k), d_k the envelope's
    distance from h(a_k) along r_k (radial_extent of the set shifted by -h(a_k)): the reach an exact
    torque would have given from where the segment actually started, stopped at the envelope (a
    segment that starts off the ray meets the envelope short of rho(r_k) along it).

  Summaries: err_time_total = sum_k err_time_k (equal to time_err_gt when no saturation encounter
  occurs), err_time_worst = max_k err_time_k, reach_last = reach_S and shortfall = ideal_S - reach_S
  (how far the last segment fell short of where an exact torque, stopped at the envelope, would have
  left it).  **The switching goal**: err_time_total <= GOAL_T_ERR and shortfall <=
  1 - GOAL_REACH: the benchmark's error budget over the whole request, and the run ends within
  1 - GOAL_REACH of the envelope's extent of the exact-torque end along the last request (for one
  segment from the origin that saturates, reach >= GOAL_REACH: the constant goal's).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import measures
from .kinematics import RotorArray, reference_momentum
from .envelope import radial_extent
from .singularity import envelope_extent, null_motion_eigenvalues, null_motion_kind
from .thresholds import (GOAL_REACH, GOAL_T_ERR, GOAL_T_REACH, INTERNAL_FRACTION, REQUEST_FLOOR,
                         SETTLE_DEG, SINGULAR_M_REL, TORQUE_LOST)

#: above this many distinct request directions (a continuously varying request) reach is not computed
#: (each costs one radial_extent: 0.02 s of CPU on average for the 4-CMG pyramid, 2 ms compiled, docs/theory.md)
MAX_REACH_DIRECTIONS = 20
#: Q's eigenvalues within this fraction of the largest one count as zero (degenerate)
DEGENERATE_RTOL = 1e-6

CLASSES = ("saturation", "elliptic", "hyperbolic", "degenerate")


def _masks(sigma: np.ndarray, failed) -> np.ndarray:
    if failed is None:
        return np.zeros(sigma.shape, dtype=bool)
    return np.asarray(failed) != 0


def working(array: RotorArray, sigma, failed=None):
    """(array of the working gimbals, their angles, the momentum of the failed ones) at one point."""
    sigma = np.asarray(sigma, dtype=float)
    if failed is None or not np.any(np.asarray(failed) != 0):
        return array, sigma, np.zeros(array.dim)
    work = np.asarray(failed) == 0
    sub = array.subset(work)
    return sub, sigma[work], array.momentum(sigma) - sub.momentum(sigma[work])


def relative_manipulability(array: RotorArray, sigma, failed=None) -> np.ndarray:
    """m_rel = sqrt(det(J J^T)) / h_ref^3 at every point, J of the working gimbals (eqs. 2.5b, 4.3)."""
    sigma = np.atleast_2d(np.asarray(sigma, dtype=float))
    masks = _masks(sigma, failed)
    out = np.empty(len(sigma))
    # no gimbal failed (most runs): one pattern, without np.unique's sort of the rows (a third of a ms)
    for pattern in (np.unique(masks, axis=0) if masks.any() else masks[:1]):
        rows = np.all(masks == pattern, axis=1)
        sub = array.subset(~pattern)
        s = sigma[rows][:, ~pattern][:, None, :]                        # (k, 1, n_work)
        J = (sub.b * np.cos(s) - sub.a * np.sin(s)) * sub.w            # (k, m, n_work)
        out[rows] = np.sqrt(np.clip(np.linalg.det(J @ np.swapaxes(J, 1, 2)), 0.0, None))
    return out / reference_momentum(array) ** 3


@dataclass(frozen=True)
class SingularPoint:
    """The class of a (near-)singular configuration and the quantities of its test."""

    kind: str               #: saturation | elliptic | hyperbolic | degenerate
    u: np.ndarray           #: singular direction, u . h >= 0
    hu: float               #: u . h, N.m.s
    envelope: float         #: the envelope's extent along u (shifted by failed gimbals' momentum), N.m.s
    Q_eigenvalues: np.ndarray


def classify_near_singular(array: RotorArray, sigma, failed=None) -> SingularPoint:
    """Class of a configuration near a singularity (eq. 3.7 with the saturation test first).

    Near a singular point J is still rank m (3), so its null space is only n - m dimensional; the
    test uses the null space of J's nearest rank-(m - 1) matrix instead: N = the right singular
    vectors of J belonging to its smallest n - m + 1 singular values (n - 2 columns for the 3-D
    array; at an exact singularity this is the null space of eq. 3.7).  u is the left singular
    vector of the smallest singular value, signed so that u . h >= 0.  Saturation: u . h >=
    INTERNAL_FRACTION x (u . h_f + sum over the working i of h_i |g_i x u|), h_f the momentum of the
    failed gimbals; otherwise, with P = diag(u . h_i) over the working gimbals and Q = N^T P N: Q
    definite -> elliptic, indefinite -> hyperbolic, an eigenvalue within DEGENERATE_RTOL of the
    largest -> degenerate.
    """
    sub, s, h_failed = working(array, sigma, failed)
    J = sub.jacobian(s)
    h = sub.momentum(s) + h_failed
    u = measures.singular_direction(J, h)
    hu = float(u @ h)
    env = float(u @ h_failed) + envelope_extent(sub, u)
    _, _, Vt = np.linalg.svd(J)
    ev = null_motion_eigenvalues(sub, s, u, Vt[sub.dim - 1:].T)     # N: (n, n - dim + 1)
    kind = "saturation" if hu >= INTERNAL_FRACTION * env else null_motion_kind(ev, DEGENERATE_RTOL)
    return SingularPoint(kind, u, hu, env, ev)


@dataclass(frozen=True)
class Encounter:
    """One singular encounter: a maximal run of points with m_rel < SINGULAR_M_REL."""

    start: float            #: time of its first point, s
    duration: float         #: to the first point after it (or the end of the run), s
    min_m_rel: float
    t_min: float            #: time of the minimum, s
    kind: str               #: class at the minimum (CLASSES)
    escaped: bool           #: m_rel rose above the threshold again before the end
    h: float                #: |h| at the minimum, N.m.s
    hu: float               #: u . h at the minimum
    envelope: float         #: the envelope's extent along u there

    @property
    def internal(self) -> bool:
        return self.kind != "saturation"

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def singular_runs(m_rel: np.ndarray, threshold: float = SINGULAR_M_REL) -> list[tuple[int, int]]:
    """(first, last) index of each maximal run of consecutive points with m_rel < threshold."""
    below = np.concatenate([[False], np.asarray(m_rel) < threshold, [False]])
    edges = np.flatnonzero(np.diff(below.astype(int)))
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2])]


def encounters(t, sigma, h, array: RotorArray, m_rel, failed=None) -> list[Encounter]:
    """The singular encounters of a trajectory (see the module docstring)."""
    t, sigma, h = np.asarray(t, float), np.asarray(sigma, float), np.asarray(h, float)
    masks = _masks(sigma, failed)
    out = []
    for a, b in singular_runs(m_rel):
        k = a + int(np.argmin(m_rel[a:b + 1]))
        p = classify_near_singular(array, sigma[k], masks[k])
        escaped = b < len(t) - 1
        out.append(Encounter(float(t[a]), float(t[b + 1] if escaped else t[-1]) - float(t[a]),
                             float(m_rel[k]), float(t[k]), p.kind, escaped, float(np.linalg.norm(h[k])),
                             p.hu, p.envelope))
    return out


def _judged(requested: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(|requested| per point, where it is above REQUEST_FLOOR x its largest: a request to judge)."""
    rn = np.linalg.norm(requested, axis=1)
    return rn, rn > REQUEST_FLOOR * (np.max(rn) if rn.size else 0.0)


def torque_error(requested, delivered) -> np.ndarray:
    """e = |delivered - requested| / |requested| per point; NaN where |requested| <= REQUEST_FLOOR x its max."""
    requested, delivered = np.asarray(requested, float), np.asarray(delivered, float)
    rn, judged = _judged(requested)
    e = np.full(len(rn), np.nan)
    e[judged] = np.linalg.norm(delivered - requested, axis=1)[judged] / rn[judged]
    return e


def lost_for_good(e: np.ndarray) -> int | None:
    """First index from which e > TORQUE_LOST at every point to the end (None if the run ends below)."""
    missed = e > TORQUE_LOST                   # NaN (no request to judge) is not missed
    if not missed.size or not missed[-1]:
        return None
    kept = np.flatnonzero(~missed)
    return int(kept[-1] + 1) if kept.size else 0


def envelope_reach(array: RotorArray, sigma, h, requested, failed=None, extent=radial_extent) -> np.ndarray | None:
    """(h . r) / rho(r) per point, r the unit request (NaN where there is none), rho(r) the largest
    momentum the array can hold along r; None when the request takes more than MAX_REACH_DIRECTIONS
    directions.  After a failure rho is that of the working gimbals' set shifted by the failed ones'
    momentum.  ``extent``: rho as a function (array, direction, offset); the default is the true
    envelope, :func:`cmgphysics.singularity.hull_radial_extent` the convex hull's distance."""
    sigma, h, requested = (np.asarray(x, float) for x in (sigma, h, requested))
    masks = _masks(sigma, failed)
    rn, judged = _judged(requested)
    r = np.where(judged[:, None], requested / np.where(judged, rn, 1.0)[:, None], np.nan)
    idx = np.flatnonzero(judged)
    # the points that share a direction (to 12 decimals), a failed-gimbal pattern and the failed
    # gimbals' momentum share rho; + 0.0 makes a rounded -0.0 the key of 0.0
    key = np.round(r[idx], 12) + 0.0
    if masks[idx].any():
        shift = np.array([working(array, sigma[k], masks[k])[2] for k in idx]).reshape(len(idx), -1)
        key = np.hstack([key, masks[idx], np.round(shift, 12) + 0.0])
    if len(key) and (key == key[0]).all():      # one direction (a constant request): no need of np.unique's sort
        first, group = np.zeros(1, dtype=int), np.zeros(len(key), dtype=int)
    else:
        _, first, group = np.unique(key, axis=0, return_index=True, return_inverse=True)
    if len(first) > MAX_REACH_DIRECTIONS:
        return None
    reach = np.full(len(h), np.nan)
    for g, i in enumerate(first):
        k, ks = idx[i], idx[group.reshape(-1) == g]
        sub, _, h_failed = working(array, sigma[k], masks[k])
        reach[ks] = h[ks] @ r[k] / extent(sub, r[k], h_failed)
    return reach


def meets_goal(t_reach, time_err_gt) -> bool:
    """The benchmark's goal for one run: reach GOAL_REACH of the envelope along the request within
    GOAL_T_REACH s with more than TORQUE_LOST torque error for at most GOAL_T_ERR s."""
    return t_reach is not None and time_err_gt is not None and t_reach <= GOAL_T_REACH \
        and time_err_gt <= GOAL_T_ERR


@dataclass
class Score:
    """A run's scores (see the module docstring); times in s, momenta in N.m.s."""

    h_ref: float
    m_rel: np.ndarray
    encounters: list[Encounter]
    torque_err: np.ndarray          #: e per point (NaN where not judged)
    torque_err_rms: float | None    #: over the points before the first saturation encounter
    torque_err_peak: float | None
    time_err_gt: float              #: time with e > TORQUE_LOST before the first saturation encounter
    t_lost_for_good: float | None
    reach: np.ndarray | None
    envelope_reached: float | None
    t_reach: float | None           #: first time reach >= GOAL_REACH
    _t: np.ndarray = None           #: the communication times

    @property
    def min_m_rel(self) -> float:
        return float(np.min(self.m_rel))

    @property
    def first_singular_index(self) -> int | None:
        """The first point with m_rel < SINGULAR_M_REL (None if none)."""
        below = np.flatnonzero(self.m_rel < SINGULAR_M_REL)
        return int(below[0]) if below.size else None

    @property
    def time_err_gt_to_reach(self) -> float:
        """Time with e > TORQUE_LOST before t_reach (the goal's error budget: on the way to GOAL_REACH of
        the envelope), or before the first saturation encounter where the run never reaches it."""
        if self.t_reach is None:
            return self.time_err_gt
        t, e = self._t, self.torque_err
        return float(np.sum(np.diff(t)[((t <= self.t_reach) & (e > TORQUE_LOST))[1:]]))

    @property
    def goal_met(self) -> bool:
        return meets_goal(self.t_reach, self.time_err_gt_to_reach)

    def counts(self) -> dict[str, int]:
        return {k: sum(e.kind == k for e in self.encounters) for k in CLASSES}


def settling_time(t, att_error, band_rad: float | None = None) -> float | None:
    """Time from the start to the first point after which att_error stays <= band to the end.

    ``band_rad``: default SETTLE_DEG.  0.0 if it never exceeds the band, None if it has not settled
    at the end.  NaN counts as outside the band.
    """
    band = math.radians(SETTLE_DEG) if band_rad is None else band_rad
    above = np.flatnonzero(~(np.asarray(att_error) <= band))
    if above.size == 0:
        return 0.0
    if above[-1] == len(t) - 1:
        return None
    return float(t[above[-1] + 1] - t[0])


def score(t, sigma, requested, delivered, h, array: RotorArray, failed=None, extent=radial_extent) -> Score:
    """Score a trajectory (arrays as in the module docstring); ``extent`` as in :func:`envelope_reach`."""
    t, sigma, h = np.asarray(t, float), np.asarray(sigma, float), np.asarray(h, float)
    m_rel = relative_manipulability(array, sigma, failed)
    enc = encounters(t, sigma, h, array, m_rel, failed)
    e = torque_error(requested, delivered)
    sat = next((x.start for x in enc if x.kind == "saturation"), None)
    window = np.ones(len(t), bool) if sat is None else t < sat
    judged = window & ~np.isnan(e)
    ew = e[judged]
    time_gt = float(np.sum(np.diff(t)[(judged & (e > TORQUE_LOST))[1:]]))    # the steps ending there
    k_lost = lost_for_good(e)
    reach = envelope_reach(array, sigma, h, requested, failed, extent)
    reached = t_reach = None
    if reach is not None:
        before = reach[:max(k_lost, 1)] if k_lost is not None else reach
        if np.any(~np.isnan(before)):
            reached = float(np.nanmax(before))
        hit = np.flatnonzero(reach >= GOAL_REACH)
        t_reach = float(t[hit[0]]) if hit.size else None
    return Score(reference_momentum(array), m_rel, enc, e,
                 float(np.sqrt(np.mean(ew ** 2))) if ew.size else None,
                 float(np.max(ew)) if ew.size else None, time_gt,
                 None if k_lost is None else float(t[k_lost]), reach, reached, t_reach, t)


@dataclass(frozen=True)
class Segment:
    """One constant segment of a switching request (module docstring)."""

    start: float            #: time of its first point, s
    end: float              #: time of its end point (the next segment's first point, or the run's last), s
    direction: np.ndarray   #: the unit request r
    err_time: float         #: time with e > TORQUE_LOST on it, saturation cut off (module docstring), s
    reach: float            #: (h(end) . r) / rho(r)
    ideal: float            #: the reach of an exact torque from h(start), stopped at the envelope


@dataclass(frozen=True)
class SwitchingScore:
    """The scores of a switching request (module docstring); times in s."""

    segments: list[Segment]

    @property
    def err_time_total(self) -> float:
        return float(sum(s.err_time for s in self.segments))

    @property
    def err_time_worst(self) -> float:
        return float(max(s.err_time for s in self.segments))

    @property
    def reach_last(self) -> float:
        return self.segments[-1].reach

    @property
    def shortfall(self) -> float:
        last = self.segments[-1]
        return float(last.ideal - last.reach)

    @property
    def goal_met(self) -> bool:
        return meets_switching_goal(self.err_time_total, self.shortfall)


def meets_switching_goal(err_time_total: float, shortfall: float) -> bool:
    """The switching goal (module docstring): at most GOAL_T_ERR s with e > TORQUE_LOST over the segments,
    and the last segment at most 1 - GOAL_REACH of the envelope short of its exact-torque end."""
    return err_time_total <= GOAL_T_ERR and shortfall <= 1.0 - GOAL_REACH


def request_segments(requested) -> list[tuple[int, int]]:
    """(first, last) index of each segment of a piecewise-constant request: the maximal runs of equal
    consecutive requests (to 1e-12 of the largest |request| element)."""
    requested = np.asarray(requested, float)
    scale = max(float(np.max(np.abs(requested))), 1e-300) if requested.size else 1.0
    change = np.flatnonzero(np.any(np.abs(np.diff(requested, axis=0)) > 1e-12 * scale, axis=1))
    starts = [0, *(change + 1).tolist()]
    return list(zip(starts, [*change.tolist(), len(requested) - 1]))


def saturation_runs(sc: Score) -> list[tuple[int, int]]:
    """(first, last) index of each encounter classed saturation."""
    return [ab for ab, enc in zip(singular_runs(sc.m_rel), sc.encounters) if enc.kind == "saturation"]


def switching_score(sc: Score, t, sigma, requested, h, array: RotorArray, failed=None,
                    extent=radial_extent) -> SwitchingScore:
    """The scores of a piecewise-constant request (module docstring) from a run's Score and its arrays
    (as for :func:`score`); ``extent`` as in :func:`envelope_reach`."""
    t, sigma, h, requested = (np.asarray(x, float) for x in (t, sigma, h, requested))
    masks = _masks(sigma, failed)
    runs = saturation_runs(sc)
    inside = np.zeros(len(t), bool)
    for a, b in runs:
        inside[a:b + 1] = True
    missed = sc.torque_err > TORQUE_LOST                 # NaN (not judged) is not missed
    dt = np.concatenate([[0.0], np.diff(t)])            # the step ending at each point
    out = []
    for a, b in request_segments(requested):
        e = min(b + 1, len(t) - 1)                        # the segment's end point
        cut = min([first for first, _ in runs if a <= first <= b], default=b + 1)
        window = np.arange(a, cut)
        lost = window[~inside[window] & missed[window]]
        size = float(np.linalg.norm(requested[a]))
        r = requested[a] / size
        sub, _, h_failed = working(array, sigma[e], masks[e])
        rho = extent(sub, r, h_failed)
        start, _, start_failed = working(array, sigma[a], masks[a])
        room = extent(start, r, start_failed - h[a])        # from h(a_k) to the envelope along r_k
        travel = min(size * float(t[e] - t[a]), room)
        out.append(Segment(float(t[a]), float(t[e]), r, float(np.sum(dt[lost])),
                           float(h[e] @ r / rho), float((h[a] @ r + travel) / rho)))
    return SwitchingScore(out)
