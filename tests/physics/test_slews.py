"""The closed-loop benchmark's random slews (cmgphysics.slews) and the sweep's [slews] table."""
from __future__ import annotations

import math
import re

import numpy as np
import pytest

from cmgphysics import pyramid
from cmgphysics.simulate import simulate_closed_loop
from cmgphysics.envelope import radial_extent
from cmgphysics.slews import axis_angle_quaternion, design_slews, ideal_slews, slew_start
from cmgphysics.spacecraft import SpacecraftModel, error_quaternion, lyapunov, principal_angle

I0 = np.diag([15.0, 12.0, 10.0])
K0 = np.array([32.0, 28.0, 24.0])
K_GAIN = 32.0


def _errors(n: int, seed: int = 3):
    rng = np.random.default_rng(seed)
    axes = rng.standard_normal((n, 3))
    angles = rng.uniform(math.radians(30), math.pi, n)
    return axes, angles, np.array([axis_angle_quaternion(a, x) for a, x in zip(axes, angles)])


def test_slew_start_has_the_drawn_angle_about_the_drawn_axis():
    q_t = np.array([0.3, -0.5, 0.1, 0.8]) / np.linalg.norm([0.3, -0.5, 0.1, 0.8])
    axis = np.array([1.0, 2.0, -2.0]) / 3.0
    e = error_quaternion(slew_start(q_t, axis, 2.0), q_t)
    assert principal_angle(e) == pytest.approx(2.0, abs=1e-12)
    assert e[1:] / np.linalg.norm(e[1:]) == pytest.approx(axis, abs=1e-12)


def test_scaling_I_k_K_keeps_the_attitude_and_scales_the_momentum():
    _, _, e0 = _errors(4)
    t, att, h = ideal_slews(I0, K_GAIN, K0, e0, 0.01, 3.0)
    t2, att2, h2 = ideal_slews(0.37 * I0, 0.37 * K_GAIN, 0.37 * K0, e0, 0.01, 3.0)
    assert np.array_equal(t, t2)
    assert np.max(np.abs(att2 - att)) < 1e-12
    assert np.max(np.abs(h2 - 0.37 * h)) < 1e-12 * np.max(np.abs(h))
    assert np.max(np.linalg.norm(h, axis=2)) > 1.0          # the slews do move momentum


def test_the_ideal_slew_is_the_lyapunov_law_exactly_delivered():
    """V = k |q_e - 1|^2 + 1/2 w' I w decreases at -w' K w (eq. 6.4-6.5): integrate that power and compare."""
    _, _, e0 = _errors(1, seed=5)
    dt = 0.01
    t, att, h = ideal_slews(I0, K_GAIN, K0, e0, dt, 8.0)
    # the body's total momentum is conserved (inertial H = 0 from rest), so I w = -h in body axes
    w = -np.linalg.solve(I0, h[0].T).T
    angle = att[0]
    V0 = lyapunov(e0[0], np.zeros(3), I0, K_GAIN)
    assert V0 == pytest.approx(2 * K_GAIN * (1 - math.cos(angle[0] / 2)))
    power = np.einsum("ti,i,ti->t", w, K0, w)
    dissipated = np.sum(0.5 * (power[1:] + power[:-1])) * dt
    kinetic = 0.5 * w[-1] @ I0 @ w[-1]
    V_end = 2 * K_GAIN * (1 - math.cos(angle[-1] / 2)) + kinetic
    assert V0 - V_end == pytest.approx(dissipated, rel=1e-4)
    assert angle[-1] < math.radians(0.5)


def test_designed_slews_ask_for_the_drawn_fraction_of_the_envelope():
    array = pyramid([1.0] * 4, 54.74)
    axes, angles, e0 = _errors(3, seed=7)
    ratios = [0.5, 0.8, 1.2]
    slews = design_slews(array, I0, K_GAIN, K0, [1, 0, 0, 0], axes, angles, ratios, 0.01, 9.0)
    _, att, h = ideal_slews(I0, K_GAIN, K0, e0, 0.01, 9.0)
    for s, r, h_i in zip(slews, ratios, h):
        hs = s.scale * h_i
        j = int(np.argmax(np.linalg.norm(hs, axis=1)))
        assert np.linalg.norm(hs[j]) / radial_extent(array, hs[j]) == pytest.approx(r, rel=1e-6)
        assert 3.0 < s.ideal_settling_time < 9.0


def test_an_array_far_from_its_limits_settles_like_the_ideal_actuator():
    """Momentum ratio 0.3 with the thesis's exact law: the array delivers the request, so the attitude
    follows the ideal slew (to the integrators' and the rate limit's small differences)."""
    array = pyramid([1.0] * 4, 54.74)
    axis, angle = np.array([0.2, -0.6, 0.77]), math.radians(100)
    (s,) = design_slews(array, I0, K_GAIN, K0, [1, 0, 0, 0], [axis], [angle], [0.3], 0.01, 10.0)
    body = SpacecraftModel(s.scale * I0, s.scale * K_GAIN, s.scale * K0)
    traj = simulate_closed_loop(array, 4, body, s.q0, np.zeros(3), 10.0, dt=2e-3, record_every=5)
    _, att_ideal, _ = ideal_slews(I0, K_GAIN, K0, [axis_angle_quaternion(axis, angle)], 0.01, 10.0)
    att = np.asarray(traj.extra["att_error"])
    assert len(att) == att_ideal.shape[1]
    assert np.max(np.abs(att - att_ideal[0])) < math.radians(1e-5)     # measured 1.8e-8 deg (0.9: 10 deg)


from support import ROOT, sweep_runs  # noqa: E402
SLEW_SWEEP = f"""
scenario = "{ROOT / 'scenarios' / 'random_slew.toml'}"
runs = 2
seed = 5
[experiment]
stop_time = 9.0
[slews]
angle_deg = [60, 120]
momentum_ratio = [0.25, 0.3]
"""


@pytest.mark.parametrize("extra,message", [
    ('[parameters]\n"spacecraft.q0" = [1.0, 0.0, 0.0, 0.0]\n', "[parameters] 'spacecraft.q0': [slews] sets"),
    ('[vary]\n"spacecraft.k" = {grid = [1.0, 2.0]}\n', "[vary] 'spacecraft.k': [slews] sets"),
    ('[vary]\n"cmg.h_wheel" = {grid = [[1.0, 1.0, 1.0, 2.0]]}\n', "[vary] 'cmg.h_wheel': [slews] sets"),
])
def test_slews_refuse_what_they_set(extra, message, fmu_dir, tmp_path):
    from orchestrator.run_list import load_sweep
    from orchestrator.sweep_file import SweepError
    p = tmp_path / "s.toml"
    p.write_text(SLEW_SWEEP + extra)
    with pytest.raises(SweepError, match=re.escape(message)):
        load_sweep(p, fmu_dir)


@pytest.mark.parametrize("table,message", [
    ("angle_deg = [30, 200]\nmomentum_ratio = [0.5, 1.2]", "angle_deg = [30, 200] must be [low, high] with 0 < low <= high <= 180"),
    ("angle_deg = [30, 180]", "[slews] needs momentum_ratio"),
    ("angle_deg = [30, 180]\nmomentum_ratio = [1.2, 0.5]\n", "momentum_ratio = [1.2, 0.5] must be"),
    ("angle = [30, 180]", "unknown key 'angle' in [slews]"),
])
def test_slews_table_mistakes_name_the_key(table, message, fmu_dir, tmp_path):
    from orchestrator.run_list import load_sweep
    from orchestrator.sweep_file import SweepError
    p = tmp_path / "s.toml"
    p.write_text(SLEW_SWEEP.split("[slews]")[0] + "[slews]\n" + table + "\n")
    with pytest.raises(SweepError, match=re.escape(message)) as exc:
        load_sweep(p, fmu_dir)
    assert str(exc.value).startswith(f"{p}:")


def test_slews_need_a_spacecraft(fmu_dir, tmp_path):
    from orchestrator.run_list import load_sweep
    from orchestrator.sweep_file import SweepError
    p = tmp_path / "s.toml"
    p.write_text(SLEW_SWEEP.replace("random_slew.toml", "sim1_constant_torque.toml"))
    with pytest.raises(SweepError, match="needs a Spacecraft instance"):
        load_sweep(p, fmu_dir)


def test_a_slew_sweep_run_asks_for_its_ratio_and_is_scored_against_the_ideal(fmu_dir, tmp_path):
    """The drawn spacecraft goes to the FMUs: at a momentum ratio of 0.25-0.3 the gimbal-rate limit
    never binds (measured: no torque error), so the exact thesis law uses that fraction of the envelope
    and settles within a few steps of the ideal actuator.  (At 0.54 the rate limit costs 0.77 s of
    more than 10 % torque error at the start, and the peak is 4 % lower.)"""
    from orchestrator.outcome import run_one
    from orchestrator.run_list import load_sweep
    from orchestrator.sweep_file import SLEW_COLUMNS
    p = tmp_path / "s.toml"
    p.write_text(SLEW_SWEEP)
    sw = load_sweep(p, fmu_dir)
    specs, files = sweep_runs(sw, fmu_dir)
    assert [c for c in sw.columns if c.startswith("slew.")] == list(SLEW_COLUMNS)
    first = specs[0]["values"]
    assert 60 <= first["slew.angle_deg"] <= 120 and 0.25 <= first["slew.momentum_ratio"] <= 0.3
    # the first draws do not depend on runs
    p.write_text(SLEW_SWEEP.replace("runs = 2", "runs = 5"))
    assert sweep_runs(load_sweep(p, fmu_dir), fmu_dir)[0][0]["values"] == first
    row = run_one(specs[0], files)
    assert row["outcome"] == "ok", row["outcome"]
    assert row["time_err_gt_10pct"] == 0.0
    assert row["max_h_frac"] == pytest.approx(first["slew.momentum_ratio"], rel=0.01)
    assert abs(row["settling_delay"]) <= 0.1
    assert row["settling_time"] == pytest.approx(first["slew.ideal_settling_time"] + row["settling_delay"])


def test_report_closed_loop_section(tmp_path):
    import csv
    from orchestrator.columns import OUTCOME_COLUMNS
    from orchestrator.report import slew_completed, slew_on_time, closed_loop_table, load_runs, paired, write_report
    from orchestrator.sweep_file import SLEW_COLUMNS
    cols = ["run_id", "draw", "law", "steering.law", *SLEW_COLUMNS, *OUTCOME_COLUMNS]
    rows = []
    for d in range(4):
        ratio = (0.55, 0.8, 1.05, 1.15)[d]
        for law, settle in ((0, (6.0, 6.5, None, None)[d]), (8, (6.0, 6.2, 7.5, 9.0)[d])):
            rows.append({"run_id": len(rows), "draw": d, "law": law, "steering.law": law, "slew.axis[1]": 1.0,
                         "slew.axis[2]": 0.0, "slew.axis[3]": 0.0, "slew.angle_deg": 90.0,
                         "slew.momentum_ratio": ratio, "slew.scale": 0.3, "slew.ideal_settling_time": 5.0,
                         "outcome": "ok", "final_att_error": 0.001, "settling_time": settle,
                         "settling_delay": None if settle is None else settle - 5.0, "torque_err_rms": 0.1})
    with open(tmp_path / "runs.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, cols, lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    runs = load_runs(tmp_path)
    table = closed_loop_table(runs)
    assert "| 0 pseudoinverse | 0.500 (2/4; 0.150-0.850) | 0.250 (1/4; 0.046-0.699) | 1.25 s |" in table
    assert "| 8 dsea | 1.000 (4/4; 0.510-1.000) | 0.250 (1/4; 0.046-0.699) | 1.85 s |" in table
    assert table.splitlines()[2].endswith("| 1/1 (0.21-1.00) | 1/1 (0.21-1.00) | - | 0/1 (0.00-0.79) | 0/1 (0.00-0.79) |")
    (p,) = paired(runs, slew_completed)
    assert (p.pairs, p.a_only, p.b_only) == (4, 0, 2)
    (p,) = paired(runs, slew_on_time)          # delays 1.0, 1.5 against 1.0, 1.2, 2.5, 4.0: on time in draw 0 only
    assert (p.pairs, p.a_only, p.b_only) == (4, 0, 0)
    write_report(tmp_path)
    assert "## Closed-loop slews" in (tmp_path / "report.md").read_text()
    assert (tmp_path / "closed_loop.png").is_file()
