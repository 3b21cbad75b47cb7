"""Preferred gimbal angles (cmgphysics.planning, `cmgsim plan`; issue 13)."""
import zlib

import numpy as np
import pytest

from cmgphysics.kinematics import pyramid
from cmgphysics.planning import null_manifold, plan, score_start, simulate_sampled, trace_null_path
from cmgphysics.scoring import score
from cmgphysics.steering import SteeringParams

ARRAY = pyramid(1.0)
ROLL = np.array([1.0, 0.0, 0.0])
TRAP = np.radians([-90.0, 0.0, 90.0, 0.0])      # the elliptic singularity of the thesis's simulation I


@pytest.fixture(scope="module")
def zero_manifold():
    return null_manifold(ARRAY, np.zeros(4))


def test_null_path_keeps_the_momentum_of_a_general_start():
    s0 = np.array([0.3, -1.1, 2.0, 0.7])
    h0 = ARRAY.momentum(s0)
    assert np.linalg.norm(h0) > 0.5
    M = null_manifold(ARRAY, s0, max_arc=4 * np.pi)
    pts = np.vstack([M.forward.sigma, M.backward.sigma])
    err = np.linalg.norm(np.array([ARRAY.momentum(s) for s in pts]) - h0, axis=1)
    assert err.max() < 1e-12
    assert M.max_h_error < 1e-12
    # it is a curve through the angles, not a point: far from sigma0 and sampled at the step
    assert M.forward.length > 2.0 and M.backward.length > 2.0
    assert np.max(np.linalg.norm(pts - s0, axis=1)) > 1.0
    gaps = np.linalg.norm(np.diff(M.forward.sigma, axis=0), axis=1)
    assert gaps.max() < 0.021
    # null motion is tangent to the null space: J dsigma = 0 to first order
    J = ARRAY.jacobian(M.forward.sigma[10])
    d = M.forward.sigma[11] - M.forward.sigma[9]
    assert np.linalg.norm(J @ d) < 1e-4 * np.linalg.norm(d)


def test_zero_momentum_loop_passes_through_the_hyperbolic_point(zero_manifold):
    # from sigma = 0 the null curve is the closed loop (x, -x, x, -x), 4 pi of arc long
    assert zero_manifold.closed
    assert zero_manifold.loop_length == pytest.approx(4 * np.pi, rel=1e-9)
    x = zero_manifold.forward.sigma[:, 0]
    assert np.allclose(zero_manifold.forward.sigma, np.column_stack([x, -x, x, -x]), atol=1e-12)
    # a step that lands exactly on (90, -90, 90, -90) deg (rank 2, N = 0): stepped across, h kept
    p = trace_null_path(ARRAY, np.zeros(4), +1, step=np.pi / 50, max_arc=1.5 * np.pi)
    assert p.passed and np.min(p.m_rel) < 1e-12
    assert np.degrees(p.sigma[-1, 0]) == pytest.approx(135.0)
    assert p.h_error.max() < 1e-12
    # a rank-deficient start has no single null direction: said, not traced
    q = trace_null_path(ARRAY, np.radians([90.0, -90.0, 90.0, -90.0]))
    assert q.end.startswith("no null motion") and len(q.arc) == 1


def test_sampled_loop_reproduces_the_benchmark_runs():
    # sweeps/benchmark_open_loop.toml's draws 0 and 9 (seed 13) with the pseudoinverse; the values are
    # those of its co-simulated runs.csv (t_reach_95, time_err_to_95, goal_met).  Draw 9 lies in a dimple
    # (the true envelope 0.940 of the hull's distance along it): held exactly, the request reaches 95 % of
    # the true envelope at 2.56 s (against the hull it never reached 95 %, and missed the goal)
    rng = np.random.default_rng([13, zlib.crc32(b"steering.torque_cmd")])
    d = rng.standard_normal((1000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    a = score_start(ARRAY, 0, d[0], np.zeros(4))
    assert a.goal_met and a.t_reach == pytest.approx(3.07) and a.time_err_gt_to_reach == 0.0
    b = score_start(ARRAY, 0, d[9], np.zeros(4))
    assert b.goal_met and b.t_reach == pytest.approx(2.56) and b.time_err_gt_to_reach == 0.0


@pytest.mark.parametrize("law, params", [(0, SteeringParams()), (4, SteeringParams())],
                         ids=["pseudoinverse", "scaled_null_motion_C1_p1"])
def test_plan_for_the_roll_torque_from_zero(zero_manifold, law, params):
    start = simulate_sampled(ARRAY, law, ROLL, sigma0=np.zeros(4), params=params)
    assert not score(start.t, start.sigma, start.requested, start.delivered, start.h, ARRAY).goal_met
    if law == 0:    # trapped where the thesis says
        assert np.allclose(start.sigma[-1], TRAP, atol=0.05)
    p = plan(ARRAY, law, ROLL, np.zeros(4), params, manifold=zero_manifold)
    assert not p.start.goal_met and p.best.goal_met and p.improved
    # the preferred start has the start's momentum and lies at the end of the path
    assert np.linalg.norm(ARRAY.momentum(p.preferred)) < 1e-12
    assert np.allclose(ARRAY.momentum(p.path[-1]), 0.0, atol=1e-12)
    assert np.allclose(np.cos(p.path[-1]), np.cos(p.preferred)) and np.allclose(p.path[0], 0.0)
    assert p.reposition_time == pytest.approx(p.arc_length / params.rate_norm_max)
    # from the preferred start, run afresh, the law meets the goal and is not trapped
    run = simulate_sampled(ARRAY, law, ROLL, sigma0=p.preferred, params=params)
    sc = score(run.t, run.sigma, run.requested, run.delivered, run.h, ARRAY)
    assert sc.goal_met
    assert not np.allclose(run.sigma[-1], TRAP, atol=0.3)
    # nearest first: every candidate nearer than it failed the goal; none farther was tried
    assert all(not c.goal_met for c in p.evaluated if abs(c.arc) < abs(p.best.arc) - 1e-12)
    assert all(abs(c.arc) <= abs(p.best.arc) + 1e-12 for c in p.evaluated)


def test_plan_keeps_a_start_that_meets_the_goal(zero_manifold):
    p = plan(ARRAY, 4, ROLL, np.zeros(4), SteeringParams(C=1.25, p=1.5), manifold=zero_manifold)
    assert p.start.goal_met and not p.improved and len(p.evaluated) == 1 and p.reposition_time == 0.0


@pytest.mark.parametrize("argv, needle", [
    (["plan", "--torque", "1", "0", "0", "--sigma0", "1,2,3"], "--sigma0 needs 4 gimbal angles"),
    (["plan", "--torque", "0", "0", "0"], "must be finite and non-zero"),
    (["plan", "--torque", "1", "0", "0", "--law", "99"], "steering.law = 99"),
    (["plan", "--torque", "1", "0", "0", "--set", "steering.nonsense=1"], "not a parameter of SteeringLaw"),
    (["plan"], "give a SCENARIO or --torque"),
    (["plan", "no/such/scenario.toml"], "scenario.toml"),
])
def test_cli_reports_a_bad_argument_in_one_line(capsys, argv, needle):
    from orchestrator.cli import main
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("cmgsim: error: ") and needle in err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_cli_prints_the_preferred_angles(capsys):
    from orchestrator.cli import main
    assert main(["plan", "--torque", "1", "0", "0", "--law", "4"]) == 0     # C = p = 1: moved 0.1 rad
    out = capsys.readouterr().out
    assert "from the start as given:  goal NOT met" in out and "from the preferred start: goal met" in out
    line = next(x for x in out.splitlines() if "preferred gimbal angles" in x)
    deg = np.array([float(v) for v in line.split("(")[1].split(")")[0].split(",")])
    assert np.allclose(deg, [-2.86, 2.86, -2.86, 2.86], atol=0.01)
    assert "0.025 s at |sigma_dot|_2 <= 4 rad/s" in out
