"""cmgphysics.scoring against configurations and trajectories whose answer is known (docs/theory.md)."""
import numpy as np
import pytest

from cmgphysics import pyramid
from cmgphysics.measures import manipulability
from cmgphysics.scoring import (classify_near_singular, encounters, lost_for_good, meets_goal,
                                relative_manipulability, score, singular_runs, torque_error)
from cmgphysics.envelope import radial_extent
from cmgphysics.singularity import envelope_extent
from cmgphysics.thresholds import SINGULAR_M_REL

ARR = pyramid(1.0)
C = np.cos(np.deg2rad(54.74))
ELLIPTIC = np.deg2rad([-90.0, 0.0, 90.0, 0.0])
HYPERBOLIC = np.deg2rad([90.0, -90.0, 90.0, -90.0])
SATURATED = np.deg2rad([90.0, 90.0, 90.0, 90.0])           # h = 4 s z, on the envelope along z
NUDGE = 1e-3 * np.array([1.0, -2.0, 0.5, 1.0])               # near the singularity, J is rank 3 again


def test_m_rel_is_m_over_the_mean_wheel_momentum_cubed():
    sigma = np.random.default_rng(1).uniform(-np.pi, np.pi, (20, 4))
    m = np.array([manipulability(ARR.jacobian(s)) for s in sigma])
    assert relative_manipulability(ARR, sigma) == pytest.approx(m, rel=1e-12)      # h = 1: m_rel = m
    assert relative_manipulability(pyramid(2.0), sigma) == pytest.approx(m, rel=1e-12)
    uneven = pyramid([1.0, 2.0, 1.0, 2.0])
    m2 = np.array([manipulability(uneven.jacobian(s)) for s in sigma])
    assert relative_manipulability(uneven, sigma) == pytest.approx(m2 / 1.5 ** 3, rel=1e-12)
    # a failed gimbal: m of the other three, still over the whole array's h_ref
    failed = np.zeros((20, 4), bool)
    failed[10:, 1] = True
    got = relative_manipulability(ARR, sigma, failed)
    three = ARR.subset([True, False, True, True])
    assert got[:10] == pytest.approx(m[:10], rel=1e-12)
    assert got[10:] == pytest.approx([manipulability(three.jacobian(s[[0, 2, 3]])) for s in sigma[10:]],
                                     rel=1e-12)


@pytest.mark.parametrize("nudge", [0.0, 1.0], ids=["at", "near"])
def test_the_reference_configurations_are_classified(nudge):
    ell = classify_near_singular(ARR, ELLIPTIC + nudge * NUDGE)
    assert ell.kind == "elliptic"
    assert ell.u == pytest.approx([1.0, 0.0, 0.0], abs=2e-3)
    assert ell.hu == pytest.approx(2 * C, abs=3e-3) and ell.envelope == pytest.approx(2 + 2 * C, abs=3e-3)
    hyp = classify_near_singular(ARR, HYPERBOLIC + nudge * NUDGE)
    assert hyp.kind == "hyperbolic" and abs(hyp.u[2]) == pytest.approx(1.0, abs=1e-5)
    assert min(hyp.Q_eigenvalues) < 0 < max(hyp.Q_eigenvalues)
    sat = classify_near_singular(ARR, SATURATED + nudge * NUDGE)
    assert sat.kind == "saturation" and sat.hu == pytest.approx(envelope_extent(ARR, [0, 0, 1]), rel=1e-5)
    assert relative_manipulability(ARR, ELLIPTIC + nudge * NUDGE)[0] < SINGULAR_M_REL


def test_singular_runs_are_maximal_runs_below_the_threshold():
    m = np.array([1, 0.04, 0.01, 0.2, 0.3, 0.049, 1, 0.0])
    assert singular_runs(m) == [(1, 2), (5, 5), (7, 7)]
    assert singular_runs(np.ones(5)) == []


def _path(a, b, k):
    return a + np.linspace(0.0, 1.0, k)[:, None] * (b - a)


def test_an_encounter_that_escapes_and_one_that_does_not():
    t = np.linspace(0.0, 2.0, 201)
    # straight through the hyperbolic point at t = 1 s and out again
    sigma = HYPERBOLIC + (t[:, None] - 1.0) * np.array([0.3, 0.1, -0.2, 0.4])
    h = np.array([ARR.momentum(s) for s in sigma])
    m = relative_manipulability(ARR, sigma)
    (e,) = encounters(t, sigma, h, ARR, m)
    below = np.flatnonzero(m < SINGULAR_M_REL)
    assert e.kind == "hyperbolic" and e.escaped
    assert e.start == t[below[0]] and e.duration == pytest.approx(t[below[-1] + 1] - t[below[0]])
    assert e.t_min == pytest.approx(1.0) and e.min_m_rel < 1e-12
    assert 0.0 < e.duration < 1.0
    # from sigma = 0 into the elliptic point (the pseudoinverse's path, docs/theory.md) and stuck there
    sigma = _path(np.zeros(4), ELLIPTIC, 201)
    h = np.array([ARR.momentum(s) for s in sigma])
    m = relative_manipulability(ARR, sigma)
    (e,) = encounters(t, sigma, h, ARR, m)
    start = t[np.argmax(m < SINGULAR_M_REL)]
    assert e.kind == "elliptic" and not e.escaped and e.internal
    assert e.start == start and e.duration == pytest.approx(2.0 - start) and e.t_min == 2.0
    assert e.h == pytest.approx(2 * C, abs=1e-3)


def test_torque_error_time_peak_rms_and_lost_for_good():
    t = np.round(np.arange(301) * 0.01, 10)                   # 0 .. 3 s
    req = np.tile([1.0, 0.0, 0.0], (301, 1))
    req[20] = 0.0                                              # no request there: not judged
    out = req.copy()
    out[100:150] *= 0.8                                         # 20 % short for 0.5 s
    out[120] = [0.5, 0.0, 0.0]                                  # peak 50 %
    out[200:210] *= 0.95                                        # 5 %: below the 10 % mark
    out[250:] = 0.0                                             # lost for good from 2.5 s
    e = torque_error(req, out)
    assert np.isnan(e[20]) and e[120] == pytest.approx(0.5) and e[105] == pytest.approx(0.2)
    assert lost_for_good(e) == 250 and lost_for_good(np.zeros(5)) is None and lost_for_good(np.ones(3)) == 0
    sigma = np.zeros((301, 4))                                  # m_rel 1.09: never singular
    h = 0.9 * t[:, None] * np.array([1.0, 0.0, 0.0])            # moving along the request
    s = score(t, sigma, req, out, h, ARR)
    assert s.encounters == []
    assert s.time_err_gt == pytest.approx(0.5 + 0.51)             # 50 steps, then 51 to the end
    assert s.torque_err_peak == pytest.approx(1.0)
    ok = ~np.isnan(e)
    assert s.torque_err_rms == pytest.approx(np.sqrt(np.mean(e[ok] ** 2)))
    assert s.t_lost_for_good == 2.5
    rho = envelope_extent(ARR, [1, 0, 0])                       # radial extent along x
    assert s.envelope_reached == pytest.approx(0.9 * 2.49 / rho, rel=1e-6)
    assert s.t_reach is None                                     # 2.7 / 3.1547 < 0.95
    s = score(t, sigma, req, req, h / 0.9 * 1.2, ARR)             # 3.6 at the end: 0.95 at 2.5 s
    assert s.t_reach == pytest.approx(t[np.argmax(1.2 * t / rho >= 0.95)]) and s.t_lost_for_good is None
    assert s.envelope_reached == pytest.approx(3.6 / rho, rel=1e-6) and s.time_err_gt == 0.0


def test_torque_error_stops_at_the_first_saturation_encounter():
    t = np.linspace(0.0, 3.0, 301)
    sigma = _path(np.zeros(4), SATURATED, 301)                   # up the z axis onto the envelope
    h = np.array([ARR.momentum(s) for s in sigma])
    req = np.tile([0.0, 0.0, 1.0], (301, 1))
    m = relative_manipulability(ARR, sigma)
    k = int(np.argmax(m < SINGULAR_M_REL))
    out = req.copy()
    out[k:] = 0.0                                                # saturated: nothing delivered
    s = score(t, sigma, req, out, h, ARR)
    (e,) = s.encounters
    assert e.kind == "saturation" and not e.escaped and e.start == t[k]
    assert s.time_err_gt == 0.0 and s.torque_err_peak == 0.0
    assert s.t_lost_for_good == t[k]
    assert s.envelope_reached == pytest.approx(h[k - 1, 2] / radial_extent(ARR, [0, 0, 1]), rel=1e-6)
    assert s.envelope_reached > 0.95 and s.t_reach is not None and s.t_reach < t[k]


def test_goal():
    assert meets_goal(3.9, 0.8) and not meets_goal(4.1, 0.0) and not meets_goal(2.0, 0.81)
    assert not meets_goal(None, 0.0)


def test_the_goals_error_budget_ends_where_the_run_reaches_95_percent():
    t = np.round(np.arange(301) * 0.01, 10)                   # 0 .. 3 s
    req = np.tile([1.0, 0.0, 0.0], (301, 1))
    rho = envelope_extent(ARR, [1, 0, 0])
    h = (1.2 * t)[:, None] * np.array([1.0, 0.0, 0.0])           # 0.95 of the envelope at 2.5 s
    out = req.copy()
    out[50:80] *= 0.5                                            # 0.3 s short on the way
    out[270:290] *= 0.5                                          # 0.2 s short after the 95 % point
    s = score(t, np.zeros((301, 4)), req, out, h, ARR)
    k95 = int(np.argmax(1.2 * t / rho >= 0.95))
    assert s.t_reach == pytest.approx(t[k95]) and k95 < 270
    assert s.time_err_gt == pytest.approx(0.5) and s.time_err_gt_to_reach == pytest.approx(0.3)
    assert s.goal_met
    out[120:170] *= 0.5                                          # another 0.5 s on the way: 0.8 s, then 0.81
    assert score(t, np.zeros((301, 4)), req, out, h, ARR).time_err_gt_to_reach == pytest.approx(0.8)
    out[170] *= 0.5
    assert not score(t, np.zeros((301, 4)), req, out, h, ARR).goal_met
    # a run that never gets there: its budget is the time before saturation, and it misses the goal
    s = score(t, np.zeros((301, 4)), req, out, 0.5 * h, ARR)
    assert s.t_reach is None and s.time_err_gt_to_reach == s.time_err_gt and not s.goal_met


def _switching_run():
    """A two-segment request scored by hand: 0.1 s steps, 0-3 s; segment 1 (points 0-9) asks for x, and
    its gimbals go onto the saturated configuration (points 0-8) and stay there; segment 2 (points 10-30)
    asks for 2 N.m along (0, 0.6, 0.8), and the gimbals come back to sigma = 0 (points 10-20).  Errors of
    50 % at points 3, 9 (inside the saturation encounter), 10 (still inside it), 25 and 26."""
    t = np.round(np.arange(31) * 0.1, 10)
    sigma = np.vstack([_path(np.zeros(4), SATURATED, 9), np.tile(SATURATED, (1, 1)), _path(SATURATED, np.zeros(4), 11),
                       np.zeros((10, 4))])
    req = np.vstack([np.tile([1.0, 0.0, 0.0], (10, 1)), np.tile([0.0, 1.2, 1.6], (21, 1))])
    out = req.copy()
    out[[3, 9, 10, 25, 26]] *= 0.5
    h = np.zeros((31, 3))
    h[10] = [1.2, 0.4, 0.0]
    h[30] = [0.2, 0.1, 0.9]
    return t, sigma, req, out, h


def test_a_switching_request_is_scored_per_segment():
    from dataclasses import replace

    from cmgphysics.scoring import request_segments, switching_score
    t, sigma, req, out, h = _switching_run()
    assert request_segments(req) == [(0, 9), (10, 30)]
    s = score(t, sigma, req, out, h, ARR)
    (enc,) = s.encounters                                  # the premise: one saturation encounter over 9 and 10
    a, b = singular_runs(s.m_rel)[0]
    assert enc.kind == "saturation" and 3 < a <= 9 and 10 <= b < 25
    def rho(sub, r, offset):
        """A ball of radius 2 N.m.s: from p = -offset along r, -p.r + sqrt((p.r)^2 - |p|^2 + 4)."""
        p = -np.asarray(offset)
        return -p @ r + np.sqrt((p @ r) ** 2 - p @ p + 4.0)
    sw = switching_score(s, t, sigma, req, h, ARR, extent=rho)
    one, two = sw.segments
    assert (one.start, one.end, two.start, two.end) == (0.0, 1.0, 1.0, 3.0)
    assert np.allclose(two.direction, [0.0, 0.6, 0.8])
    # segment 1: point 3 counts, 9 is after the saturation encounter that starts in it; segment 2:
    # point 10 is inside that encounter (begun in segment 1), 25 and 26 count
    assert one.err_time == pytest.approx(0.1) and two.err_time == pytest.approx(0.2)
    assert one.reach == pytest.approx(1.2 / 2.0)                              # h(1 s) . x / 2
    assert one.ideal == pytest.approx(1.0 / 2.0)              # (0 + min(1 N.m x 1 s, 2)) / 2: inside the ball
    assert two.reach == pytest.approx((0.1 * 0.6 + 0.9 * 0.8) / 2.0)          # 0.39
    # from h(1 s) = (1.2, 0.4, 0), p.r = 0.24, |p|^2 = 1.6: the ball is d = -0.24 + sqrt(2.4576) away along r,
    # less than the 2 N.m x 2 s asked for, so the exact torque stops there: (0.24 + d) / 2 = sqrt(2.4576) / 2
    ideal = np.sqrt(2.4576) / 2.0
    assert two.ideal == pytest.approx(ideal)
    assert sw.err_time_total == pytest.approx(0.3) and sw.err_time_worst == pytest.approx(0.2)
    assert sw.reach_last == two.reach and sw.shortfall == pytest.approx(ideal - 0.39)
    assert not sw.goal_met                                   # 0.39 short
    h[30] = 2.0 * (ideal - 0.04) * np.array([0.0, 0.6, 0.8])   # 0.04 short: within 1 - GOAL_REACH
    sw = switching_score(s, t, sigma, req, h, ARR, extent=rho)
    assert sw.shortfall == pytest.approx(0.04) and sw.goal_met
    # without the saturation encounter every point with 50 % error counts: 0.2 s in segment 1, 0.3 s in 2
    clear = replace(s, m_rel=np.ones(31), encounters=[])
    sw = switching_score(clear, t, sigma, req, h, ARR, extent=rho)
    assert [x.err_time for x in sw.segments] == pytest.approx([0.2, 0.3])
    assert sw.err_time_total == pytest.approx(0.5)
    # 0.9 s over the budget: not met, whatever the reach
    out[[11, 12, 13, 14]] *= 0.5
    s = score(t, sigma, req, out, h, ARR)
    sw = switching_score(replace(s, m_rel=np.ones(31), encounters=[]), t, sigma, req, h, ARR, extent=rho)
    assert sw.err_time_total == pytest.approx(0.9) and sw.shortfall == pytest.approx(0.04) and not sw.goal_met


def test_the_switching_reach_is_along_the_true_envelope_by_default():
    from cmgphysics.scoring import switching_score
    t, sigma, req, out, h = _switching_run()
    s = score(t, sigma, req, out, h, ARR)
    sw = switching_score(s, t, sigma, req, h, ARR)
    r = np.array([0.0, 0.6, 0.8])
    assert sw.segments[0].reach == pytest.approx(1.2 / radial_extent(ARR, [1.0, 0.0, 0.0]))
    assert sw.reach_last == pytest.approx(h[30] @ r / radial_extent(ARR, r))
