"""Monte Carlo sweeps (orchestrator.sweep) and their report (orchestrator.report).

Small sweeps of the open-loop simulation I (1.5 s at 10 ms) keep this file fast; what is checked is
that the rows do not depend on how the runs were scheduled: one worker, two workers, a Dask cluster,
or an interrupted sweep continued with resume.
"""
import csv
import io
import math
from pathlib import Path

import numpy as np
import pytest

from cmgphysics import pyramid
from cmgphysics.singularity import envelope_extent
from orchestrator.plots import FigureFormat
from orchestrator.report import law_stats, load_runs, markdown_table, write_report
from cmgphysics.scoring import settling_time
from cmgphysics.thresholds import INTERNAL_FRACTION
from orchestrator.outcome import run_one
from orchestrator.run_list import load_sweep
from orchestrator.run import run_scenario
from orchestrator.runs_csv import read_rows
from orchestrator.sweep import run_sweep
from orchestrator.sweep_file import SweepError

from support import ROOT, sweep_runs
SIM1 = ROOT / "scenarios" / "sim1_constant_torque.toml"
R2R = ROOT / "scenarios" / "rest_to_rest.toml"
ELLIPTIC_H = 2 * np.cos(np.deg2rad(54.74))

SMALL = f"""
description = "test sweep"
scenario = "{SIM1}"
runs = 4
seed = 7

[experiment]
stop_time = 1.5
step = 0.01

[vary]
"steering.law" = {{grid = [0, 4]}}
"steering.torque_cmd" = {{distribution = "unit_sphere"}}
"steering.C" = {{distribution = "uniform", low = 0.5, high = 2.0}}
"""


def write(folder: Path, text: str, name="sweep.toml") -> Path:
    p = folder / name
    p.write_text(text)
    return p


def by_id(folder: Path) -> dict[int, dict]:
    header, rows = read_rows(folder / "runs.csv")
    return {int(r["run_id"]): r for r in rows}


#: the columns of runs.csv that the scoring computes through numpy's BLAS or LAPACK (cmgphysics.scoring,
#: orchestrator.outcome: m from det(J J^T), the momentum and envelope dot products and matrix-vector
#: products, radial_extent's norm), whose last bits depend on the kernels OpenBLAS picks
LINALG_COLUMNS = ("min_m", "min_m_rel", "h_at_first_singular", "hu_at_first_singular", "envelope_at_first_singular",
                  "envelope_reached", "max_h_frac")
#: their relative tolerance where the rows come from another OpenBLAS set-up: a few ulps of a dot product
#: or an LU step, amplified at most by the conditioning of a 3 x 3 det near a singularity (m_rel >= 0.01 here)
LINALG_RTOL = 1e-9


def same_rows(a: dict, b: dict, linalg_rtol: float | None = None):
    """Every column equal as written (full repr precision), except the wall time; with ``linalg_rtol``
    the LINALG_COLUMNS within it instead."""
    assert sorted(a) == sorted(b)
    loose = LINALG_COLUMNS if linalg_rtol is not None else ()
    for k in a:
        ra = {c: v for c, v in a[k].items() if c != "wall_time_s" and c not in loose}
        rb = {c: v for c, v in b[k].items() if c != "wall_time_s" and c not in loose}
        assert ra == rb, k
        for c in loose:
            x, y = a[k][c], b[k][c]
            assert (x == y) if "" in (x, y) else math.isclose(float(x), float(y), rel_tol=linalg_rtol), (k, c, x, y)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    return write(tmp_path_factory.mktemp("sweepfile"), SMALL)


@pytest.fixture(scope="module")
def one_worker(small, fmu_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("one")
    res = run_sweep(small, out, workers=1, fmu_dir=fmu_dir)
    assert (res.total, res.ran, res.failed, res.complete) == (8, 8, 0, True)
    return by_id(out)


# ------------------------------------------------------------------ the run list

def test_run_list_is_grid_times_draws_fixed_by_the_seed(small, fmu_dir, tmp_path):
    sw = load_sweep(small, fmu_dir)
    specs, _ = sweep_runs(sw, fmu_dir)
    assert [s["run_id"] for s in specs] == list(range(8))
    assert [s["law"] for s in specs] == [0, 4] * 4                 # draw by draw, every law per draw
    for s in specs:
        tau = [s["values"][f"steering.torque_cmd[{i}]"] for i in (1, 2, 3)]
        assert np.linalg.norm(tau) == pytest.approx(1.0, abs=1e-12)
        assert 0.5 <= s["values"]["steering.C"] < 2.0
        assert s["inputs"]["steering.torque_cmd"] == tau
        assert ("steering.C", s["values"]["steering.C"]) in s["overrides"]
    # the same draw for both laws: a paired comparison
    assert specs[0]["values"]["steering.torque_cmd[1]"] == specs[1]["values"]["steering.torque_cmd[1]"]
    assert specs[0]["values"]["steering.torque_cmd[1]"] != specs[2]["values"]["steering.torque_cmd[1]"]
    # reloading gives the same draws; another seed other ones
    again, _ = sweep_runs(load_sweep(small, fmu_dir), fmu_dir)
    assert [s["values"] for s in again] == [s["values"] for s in specs]
    other, _ = sweep_runs(load_sweep(write(tmp_path, SMALL.replace("seed = 7", "seed = 8")), fmu_dir), fmu_dir)
    assert other[0]["values"]["steering.torque_cmd[1]"] != specs[0]["values"]["steering.torque_cmd[1]"]
    # each variable has its own stream: varying one more thing leaves the directions as they were
    more = SMALL + '"cmg.gimbal_angle0" = {distribution = "uniform", low = -0.1, high = 0.1}\n'
    more_specs, _ = sweep_runs(load_sweep(write(tmp_path, more, "more.toml"), fmu_dir), fmu_dir)
    for s, t in zip(specs, more_specs):
        assert {k: v for k, v in t["values"].items() if not k.startswith("cmg.")} == s["values"]
        assert all(-0.1 <= t["values"][f"cmg.gimbal_angle0[{i}]"] < 0.1 for i in range(1, 5))


def test_random_attitude_is_a_unit_quaternion_with_nonnegative_scalar(fmu_dir, tmp_path):
    text = f"""scenario = "{R2R}"
runs = 200
[vary]
"spacecraft.q_target" = {{distribution = "random_attitude"}}
"""
    specs, _ = sweep_runs(load_sweep(write(tmp_path, text), fmu_dir), fmu_dir)
    q = np.array([[s["values"][f"spacecraft.q_target[{i}]"] for i in range(1, 5)] for s in specs])
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    assert np.all(q[:, 0] >= 0)
    # uniform on SO(3): the vector part points everywhere (mean near 0), E[q0^2] = 1/4 for each element
    assert np.all(np.abs(q[:, 1:].mean(axis=0)) < 0.1)
    assert np.mean(q ** 2, axis=0) == pytest.approx([0.25] * 4, abs=0.06)


BAD = [
    ('nonsense = 1\n', "unknown key 'nonsense'", 1),
    ('runs = 0\n', "runs = 0 must be an integer >= 1", 1),
    ('seed = "x"\n', "seed = 'x' must be an integer", 1),
    ('[experiment]\nstep = -0.01\n', "step = -0.01 must be a positive number", 2),
    ('[experiment]\nstart_time = 1.0\n', "unknown key 'start_time' in [experiment]", 2),
    ('[vary]\n"steering.lw" = {grid = [1.0]}\n', "steering has no variable 'lw'", 2),
    ('[vary]\n"ship.law" = {grid = [1]}\n', "unknown instance 'ship'", 2),
    ('[vary]\n"steering.C" = {distribution = "gaussian", mean = 1}\n', "unknown distribution 'gaussian'", 2),
    ('[vary]\n"steering.C" = {distribution = "uniform", low = 2.0, high = 1.0}\n', "must be below high", 2),
    ('[vary]\n"steering.C" = {distribution = "uniform", low = 0.5}\n', "uniform needs high", 2),
    ('[vary]\n"steering.C" = {distribution = "normal", mean = 1.0, std = "big"}\n', "'big' is not a finite number",
     2),
    ('[vary]\n"steering.law" = {distribution = "uniform", low = 0, high = 5}\n', "is an Integer", 2),
    ('[vary]\n"steering.law" = {grid = [0, 1.5]}\n', "is an Integer, got 1.5", 2),
    ('[vary]\n"cmg.gimbal_angle0" = {distribution = "unit_sphere"}\n', "has 4 element(s)", 2),
    ('[vary]\n"steering.torque_cmd" = {grid = [[1.0, 0.0]]}\n', "has 2 value(s)", 2),
    ('[vary]\n"steering.gimbal_angle" = {grid = [[0.0, 0.0, 0.0, 0.0]]}\n', "is connected in the scenario", 2),
    ('[vary]\n"cmg.h" = {grid = [[0.0, 0.0, 0.0]]}\n', "only parameters and unconnected inputs", 2),
    ('[vary]\n"steering.C" = {grid = [1.0], distribution = "uniform"}\n', "exactly one of grid or distribution", 2),
    ('[vary]\n"steering.C" = 1.0\n', "expected {grid = [...]}", 2),
]
#: a switching_unit_sphere request on the 4 s of sim1 (step 5 ms)
SWITCH = '[vary]\n"steering.torque_cmd" = {{distribution = "switching_unit_sphere", {}}}\n'
BAD += [
    (SWITCH.format("segments = 2"), "segments = 2 must be a non-empty list of integers >= 1", 2),
    (SWITCH.format("segments = [0, 2]"), "segments = [0, 2] must be a non-empty list of integers >= 1", 2),
    (SWITCH.format("segments = [2.5]"), "segments = [2.5] must be a non-empty list of integers >= 1", 2),
    (SWITCH.format("segments = []"), "segments = [] must be a non-empty list", 2),
    (SWITCH.format("segments = [true]"), "segments = [True] must be a non-empty list", 2),
    (SWITCH.format("duration = 4.0"), "switching_unit_sphere needs segments", 2),
    (SWITCH.format('segments = [2], duration = "4 s"'), "duration = '4 s' must be a positive number of seconds", 2),
    (SWITCH.format("segments = [2], min_segment = -0.5"), "min_segment = -0.5 must be a positive number", 2),
    (SWITCH.format("segments = [2], mean = 1"), "unknown key(s) ['mean'] for switching_unit_sphere (segments, "
     "duration, min_segment)", 2),
    (SWITCH.format("segments = [2, 5], min_segment = 1.0"), "5 segments of at least min_segment = 1 s do not fit in "
     "duration = 4 s", 2),
    (SWITCH.format("segments = [2], duration = 5.0"), "duration = 5 s is longer than the run (4 s", 2),
    (SWITCH.format("segments = [2], min_segment = 0.001"), "min_segment = 0.001 s is shorter than the step (0.005 s)",
     2),
    ('[vary]\n"steering.C" = {distribution = "switching_unit_sphere", segments = [2]}\n',
     "switching_unit_sphere draws a piecewise-constant unit torque request, the input torque_cmd of a SteeringLaw", 2),
]


@pytest.mark.parametrize("extra,message,line", BAD, ids=[b[1][:30] for b in BAD])
def test_sweep_file_mistakes_are_one_line_errors_naming_file_and_line(extra, message, line, fmu_dir, tmp_path):
    head = f'scenario = "{SIM1}"\n'
    if "runs" not in extra:
        head += "runs = 2\n" if "distribution" in extra else ""
    p = write(tmp_path, head + extra)
    with pytest.raises(SweepError) as exc:
        load_sweep(p, fmu_dir)
    text = str(exc.value)
    assert "\n" not in text
    assert message in text
    want = head.count("\n") + line
    assert text.startswith(f"{p}:{want}:"), text


def _switching_draws(specs: list[dict], most: int = 3) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """(S, switch times, directions (S, 3)) of each spec, read back from its varied values."""
    out = []
    for s in specs:
        v = s["values"]
        S = int(v["steering.torque_cmd.segments"])
        times = np.array([v[f"steering.torque_cmd.t_switch[{j}]"] for j in range(1, S)])
        dirs = np.array([[v[f"steering.torque_cmd.direction[{k},{i}]"] for i in (1, 2, 3)] for k in range(1, S + 1)])
        assert all(v[f"steering.torque_cmd.t_switch[{j}]"] is None for j in range(S, most))
        assert all(v[f"steering.torque_cmd.direction[{k},{i}]"] is None for k in range(S + 1, most + 1) for i in (1, 2, 3))
        out.append((S, times, dirs))
    return out


def test_switching_draws_are_reproducible_and_distributed_as_documented(fmu_dir, tmp_path):
    """Two or three segments equally likely, each at least min_segment long and together the duration,
    the segments' lengths uniform on that simplex (a single switch uniform in [0.5, 3.5] s), directions
    uniform on the sphere; the run's input is the piecewise-constant table of the draw; a draw depends
    on the seed, the variable and its index only."""
    text = f"""scenario = "{SIM1}"
runs = 600
seed = 4
[vary]
"steering.torque_cmd" = {{distribution = "switching_unit_sphere", segments = [2, 3], duration = 4.0}}
"""
    sw = load_sweep(write(tmp_path, text), fmu_dir)
    assert sw.switching.spec["min_segment"] == 0.5 and sw.switching.spec["max_segments"] == 3
    specs, _ = sweep_runs(sw, fmu_dir)
    draws = _switching_draws(specs)
    counts = np.bincount([S for S, _, _ in draws], minlength=4)
    assert counts[0] == counts[1] == 0 and abs(counts[2] - 300) < 4 * np.sqrt(150)      # 4 sigma of Binomial(600, 1/2)
    for (S, times, dirs), spec in zip(draws, specs):
        lengths = np.diff([0.0, *times, 4.0])
        assert lengths.size == S and np.all(lengths >= 0.5 - 1e-12) and lengths.sum() == pytest.approx(4.0)
        assert np.allclose(np.linalg.norm(dirs, axis=1), 1.0)
        assert spec["inputs"]["steering.torque_cmd"] == {"time": [0.0, *times], "values": dirs.tolist(),
                                                         "interpolation": "previous"}
    one = np.array([times[0] for S, times, _ in draws if S == 2])                      # uniform in [0.5, 3.5]
    assert one.min() >= 0.5 and one.max() <= 3.5
    assert one.mean() == pytest.approx(2.0, abs=4 * 3.0 / np.sqrt(12 * one.size))
    assert np.mean(one < 2.0) == pytest.approx(0.5, abs=4 * 0.5 / np.sqrt(one.size))
    three = np.array([np.diff([0.0, *times, 4.0]) for S, times, _ in draws if S == 3])
    # each length is 0.5 + 2.5 x Beta(1, 2): mean 0.5 + 2.5 / 3, standard deviation 2.5 / sqrt(18)
    assert three.mean(axis=0) == pytest.approx([0.5 + 2.5 / 3] * 3, abs=4 * 2.5 / np.sqrt(18 * len(three)))
    dirs = np.vstack([d for _, _, d in draws])
    assert np.all(np.abs(dirs.mean(axis=0)) < 4 / np.sqrt(3 * len(dirs)))               # uniform: mean 0,
    assert np.mean(dirs ** 2, axis=0) == pytest.approx([1 / 3] * 3, abs=0.05)          # E[x_i^2] = 1/3
    # the same draws again, the first ones with fewer runs, and with another variable varying
    again, _ = sweep_runs(load_sweep(write(tmp_path, text, "again.toml"), fmu_dir), fmu_dir)
    assert [s["values"] for s in again] == [s["values"] for s in specs]
    fewer = text.replace("runs = 600", "runs = 7") + '"steering.C" = {distribution = "uniform", low = 1.0, high = 2.0}\n'
    fewer, _ = sweep_runs(load_sweep(write(tmp_path, fewer, "fewer.toml"), fmu_dir), fmu_dir)
    assert [{k: x for k, x in s["values"].items() if k != "steering.C"} for s in fewer] == \
        [s["values"] for s in specs[:7]]
    other, _ = sweep_runs(load_sweep(write(tmp_path, text.replace("seed = 4", "seed = 5"), "other.toml"), fmu_dir),
                          fmu_dir)
    assert [s["values"] for s in other] != [s["values"] for s in specs]
    # one segment: a constant unit request, no switch time
    single = text.replace("segments = [2, 3]", "segments = [1]").replace("runs = 600", "runs = 3")
    sw = load_sweep(write(tmp_path, single, "single.toml"), fmu_dir)
    assert sw.switching.names == ["steering.torque_cmd.segments"] + [f"steering.torque_cmd.direction[1,{i}]"
                                                                      for i in (1, 2, 3)]
    assert all(s["inputs"]["steering.torque_cmd"]["time"] == [0.0] for s in sweep_runs(sw, fmu_dir)[0])


def test_a_switching_sweep_runs_and_writes_its_columns(fmu_dir, tmp_path):
    """Four runs of 1 s: the draw's columns after the law, the switch_ scores after the outcome
    columns, consistent with each other and with the draw; the constant request's goal empty; the
    report's switching section with its paired comparison."""
    from cmgphysics.envelope import radial_extent
    from cmgphysics.thresholds import GOAL_REACH, GOAL_T_ERR
    from orchestrator.columns import OUTCOME_COLUMNS, switch_draw_names, switch_score_names
    text = f"""scenario = "{SIM1}"
runs = 2
seed = 9
[experiment]
stop_time = 1.0
step = 0.01
[vary]
"steering.law" = {{grid = [1, 8]}}
"steering.torque_cmd" = {{distribution = "switching_unit_sphere", segments = [2, 3], min_segment = 0.2}}
"""
    path = write(tmp_path, text)
    sw = load_sweep(path, fmu_dir)
    assert sw.switching.spec["duration"] == 1.0                       # the run's length by default
    names = switch_draw_names("steering.torque_cmd", 3)
    assert sw.columns == ["run_id", "draw", "law", *names, *OUTCOME_COLUMNS, *switch_score_names(3)]
    out = tmp_path / "out"
    res = run_sweep(path, out, workers=1, fmu_dir=fmu_dir)
    assert (res.total, res.ran, res.failed) == (4, 4, 0)
    header, _ = read_rows(out / "runs.csv")
    assert header == sw.columns
    rows = load_runs(out)
    for r in rows:
        S = int(float(r["steering.torque_cmd.segments"]))
        assert r["outcome"] != "" and not r["outcome"].startswith("failed")
        assert all(r[c] is None for c in ("envelope_reached", "t_reach_95", "time_err_to_95", "goal_met"))
        err = [r[f"switch_err_time[{k}]"] for k in range(1, S + 1)]
        reach = [r[f"switch_reach[{k}]"] for k in range(1, S + 1)]
        ideal = [r[f"switch_reach_ideal[{k}]"] for k in range(1, S + 1)]
        assert None not in err + reach + ideal
        assert all(r[f"switch_{c}[{k}]"] is None for c in ("err_time", "reach", "reach_ideal") for k in range(S + 1, 4))
        assert r["switch_err_time_total"] == pytest.approx(sum(err)) and r["switch_err_time_worst"] == max(err)
        assert r["switch_reach_last"] == reach[-1]
        assert r["switch_shortfall"] == pytest.approx(ideal[-1] - reach[-1])
        assert r["switch_goal_met"] == int(r["switch_err_time_total"] <= GOAL_T_ERR
                                           and r["switch_shortfall"] <= 1 - GOAL_REACH)
        # the first segment starts from h = 0 and ends at the first communication point at or after
        # the first switch: an exact torque reaches that time (x 1 N.m) over the envelope along it
        t1 = math.ceil(round(float(r["steering.torque_cmd.t_switch[1]"]) / 0.01, 9)) * 0.01
        d1 = [float(r[f"steering.torque_cmd.direction[1,{i}]"]) for i in (1, 2, 3)]
        assert ideal[0] == pytest.approx(t1 / radial_extent(pyramid(1.0), d1), rel=1e-9)
        assert reach[0] == pytest.approx(ideal[0], abs=0.01)          # no singularity in 1 s: the torque is delivered
    assert {r["draw"] for r in rows} == {"0", "1"} and {r["law"] for r in rows} == {1, 8}
    text, _ = write_report(out)
    report = (out / "report.md").read_text()
    assert "## Switching requests" in report and "### Paired comparisons of the switching goal" in report
    assert "| 1 sr_inverse | 8 dsea | 2 |" in report
    assert "switch_reach" not in text                                # scores are not grid settings


def test_boolean_inputs_vary_by_grid_or_choice(fmu_dir, tmp_path):
    text = f"""scenario = "{SIM1}"
[vary]
"cmg.failed[1]" = {{grid = [false, true]}}
"steering.failed[1]" = {{grid = [false, true]}}
"""
    specs, _ = sweep_runs(load_sweep(write(tmp_path, text), fmu_dir), fmu_dir)
    assert [(s["inputs"]["cmg.failed[1]"], s["inputs"]["steering.failed[1]"]) for s in specs] == \
        [([False], [False]), ([False], [True]), ([True], [False]), ([True], [True])]
    bad = text.replace("{grid = [false, true]}", '{distribution = "uniform", low = 0, high = 1}', 1)
    with pytest.raises(SweepError, match="is a Boolean: vary it with a grid"):
        load_sweep(write(tmp_path, "runs = 2\n" + bad, "bad.toml"), fmu_dir)
    with pytest.raises(SweepError, match="is a Boolean, got 0"):
        load_sweep(write(tmp_path, text.replace("[false, true]", "[0, 1]", 1), "bad2.toml"), fmu_dir)


def test_scenario_and_runs_without_random_variables_are_checked(fmu_dir, tmp_path):
    with pytest.raises(SweepError, match="no such file"):
        load_sweep(write(tmp_path, 'scenario = "missing.toml"\n'), fmu_dir)
    with pytest.raises(SweepError, match="nothing in \\[vary\\] is random"):
        load_sweep(write(tmp_path, f'scenario = "{SIM1}"\nruns = 5\n[vary]\n"steering.law" = {{grid = [0]}}\n'),
                   fmu_dir)
    # the scenario path is relative to the sweep file
    sub = tmp_path / "sweeps"
    sub.mkdir()
    (tmp_path / "scen.toml").write_text(SIM1.read_text())
    sw = load_sweep(write(sub, 'scenario = "../scen.toml"\n[vary]\n"steering.law" = {grid = [0, 3]}\n'), fmu_dir)
    assert sw.scenario == (tmp_path / "scen.toml").resolve() and sw.total == 2


# ------------------------------------------------------------------ one run

def test_run_one_tells_an_internal_singularity_from_saturation(fmu_dir, tmp_path):
    """The thesis's simulation I (1, 0, 0) N.m: the pseudoinverse is trapped at the elliptic
    singularity |h| = 2 cos(beta) = 1.155, the scaled null motion law reaches the envelope (3.155)."""
    text = f"""scenario = "{SIM1}"
[experiment]
stop_time = 3.4
step = 0.01
[vary]
"steering.law" = {{grid = [0, 4]}}
"""
    sw = load_sweep(write(tmp_path, text), fmu_dir)
    specs, files = sweep_runs(sw, fmu_dir)
    pinv, snm = (run_one(s, files) for s in specs)
    extent = envelope_extent(pyramid(1.0), [1.0, 0.0, 0.0])
    assert pinv["outcome"] == "internal_singularity"
    assert pinv["h_at_first_singular"] == pytest.approx(ELLIPTIC_H, abs=5e-3)
    assert pinv["hu_at_first_singular"] == pytest.approx(ELLIPTIC_H, abs=5e-3)     # u = x
    assert pinv["envelope_at_first_singular"] == pytest.approx(extent, rel=1e-3)
    assert pinv["max_h"] < ELLIPTIC_H + 5e-3 and pinv["min_m"] < 0.05
    assert 1.1 < pinv["t_first_singular"] < 1.3
    assert snm["outcome"] == "saturation"
    assert snm["hu_at_first_singular"] >= INTERNAL_FRACTION * snm["envelope_at_first_singular"]
    assert snm["h_at_first_singular"] == pytest.approx(extent, rel=1e-2)
    assert snm["envelope_at_first_singular"] == pytest.approx(extent, rel=1e-3)
    assert snm["max_h_frac"] == pytest.approx(1.0, abs=0.01)
    assert snm["t_first_singular"] > 3.0
    assert pinv["final_att_error"] is None and pinv["settling_time"] is None      # open loop
    assert pinv["wall_time_s"] > 0
    # the scores: the pseudoinverse meets one elliptic encounter at 1.21 s and stays in it; its torque is
    # lost for good from 1.12 s (the rate limit on the way in), at 35 % of the envelope along x
    assert (pinv["n_encounters"], pinv["n_internal"], pinv["n_elliptic"], pinv["n_saturation"]) == (1, 1, 1, 0)
    assert pinv["first_encounter_class"] == "elliptic" and pinv["trapped"] == "elliptic"
    assert pinv["time_in_singular"] == pytest.approx(3.4 - pinv["t_first_singular"])
    assert pinv["min_m_rel"] == pytest.approx(pinv["min_m"], rel=1e-9)                # h_wheel = 1
    assert pinv["t_lost_for_good"] <= pinv["t_first_singular"] and pinv["time_err_gt_10pct"] > 2.0
    assert 0.33 < pinv["envelope_reached"] < ELLIPTIC_H / extent + 1e-3
    assert pinv["t_reach_95"] is None and pinv["goal_met"] == 0
    # the scaled null motion law meets only the envelope, reaches 95 % of it at 3.03 s, with more than
    # 10 % torque error for 0.21 s before (the rate limit binds from 2.99 s, docs/thesis_results.md)
    assert (snm["n_encounters"], snm["n_internal"], snm["n_saturation"]) == (1, 0, 1)
    assert snm["first_encounter_class"] == "saturation" and snm["trapped"] == "saturation"
    assert 0.1 < snm["time_err_gt_10pct"] < 0.3 and snm["time_err_gt_10pct"] < snm["time_err_gt_10pct_total"]
    assert snm["envelope_reached"] > 0.95 and 2.9 < snm["t_reach_95"] < 3.2 and snm["goal_met"] == 1


def test_a_stalled_law_is_stalled_not_ok(fmu_dir, tmp_path):
    """The extended Jacobian law in one direction of the shipped sweep (draw 0): det J_e reaches 0 at
    t = 0.4 s with m = 1.1, the rates hit their limit and the torque collapses (the extra singularities
    of J_e the thesis criticises); the array itself never comes near a singular point."""
    text = f"""scenario = "{SIM1}"
[experiment]
stop_time = 1.0
step = 0.01
[inputs]
"steering.torque_cmd" = [0.6040454107506388, 0.7103145252156308, -0.36136189204007807]
[vary]
"steering.law" = {{grid = [3, 4]}}
"""
    specs, files = sweep_runs(load_sweep(write(tmp_path, text), fmu_dir), fmu_dir)
    ej, snm = (run_one(s, files) for s in specs)
    assert ej["outcome"] == "stalled" and ej["min_m"] > 1.0 and ej["t_first_singular"] is None
    assert 0.2 < ej["t_first_err_gt_10pct"] < 0.6 and ej["max_h"] < 0.7
    assert ej["time_err_gt_10pct_total"] == pytest.approx(1.0 - ej["t_first_err_gt_10pct"], abs=0.02)
    assert snm["outcome"] == "ok" and snm["t_first_err_gt_10pct"] is None and snm["time_err_gt_10pct_total"] == 0.0
    assert snm["max_h"] == pytest.approx(1.0, abs=0.01)


def test_a_failing_run_is_a_row(fmu_dir, tmp_path):
    text = f'scenario = "{SIM1}"\n[experiment]\nstop_time = 0.1\n[vary]\n"steering.rate_norm_max" = {{grid = [-1.0]}}\n'
    sw = load_sweep(write(tmp_path, text), fmu_dir)
    specs, files = sweep_runs(sw, fmu_dir)
    row = run_one(specs[0], files)
    assert row["outcome"].startswith("failed: ") and "rate_norm_max" in row["outcome"]
    assert "\n" not in row["outcome"]
    assert row["run_id"] == 0 and row["min_m"] is None and row["wall_time_s"] >= 0


def test_closed_loop_rows_have_attitude_error_and_settling_time(fmu_dir, tmp_path):
    text = f"""scenario = "{R2R}"
runs = 2
seed = 3
[experiment]
stop_time = 2.0
step = 0.05
[vary]
"spacecraft.q_target" = {{distribution = "random_attitude"}}
"""
    sw = load_sweep(write(tmp_path, text), fmu_dir)
    specs, files = sweep_runs(sw, fmu_dir)
    for spec in specs:
        row = run_one(spec, files)
        assert row["outcome"] == "ok", row["outcome"]
        assert row["law"] == 4                                   # the scenario's law
        assert row["final_att_error"] > math.radians(1.0)      # 2 s is far from settled
        assert row["settling_time"] is None


def test_envelope_distance_along_a_gimbal_axis():
    """hull_radial_extent along g1: the ray meets the hull's flat face normal to g1 (the disc CMG 1 sweeps
    with the others saturated), so the distance is envelope_extent along g1 (checked in test_singularity)."""
    from cmgphysics.singularity import hull_radial_extent
    arr = pyramid(1.0)
    g1 = arr.axes[:, 0]
    assert hull_radial_extent(arr, g1) == pytest.approx(envelope_extent(arr, g1), rel=1e-9)
    near = g1 + 1e-7 * np.cross(g1, [0.0, 1.0, 0.0])
    assert hull_radial_extent(arr, g1) == pytest.approx(hull_radial_extent(arr, near), abs=1e-6)


def test_envelope_distance_along_a_direction():
    """hull_radial_extent: on the envelope for every saturated configuration, below the support value
    envelope_extent along the same direction where the envelope's normal is not radial."""
    from cmgphysics.singularity import singular_angles
    from cmgphysics.singularity import hull_radial_extent
    arr = pyramid(1.0)
    assert hull_radial_extent(arr, [1.0, 0.0, 0.0]) == pytest.approx(envelope_extent(arr, [1, 0, 0]), rel=1e-9)
    rng = np.random.default_rng(5)
    below = []
    for u in rng.standard_normal((20, 3)):
        u /= np.linalg.norm(u)
        h = arr.momentum(singular_angles(arr, u, np.ones(4)))       # the saturated point with normal u
        assert hull_radial_extent(arr, h) == pytest.approx(np.linalg.norm(h), rel=1e-6)
        below.append(np.linalg.norm(h) / envelope_extent(arr, h))
    # the support value along h is no saturation test: saturated points would pass for internal ones
    assert max(below) <= 1 + 1e-12 and min(below) < INTERNAL_FRACTION


def test_the_benchmarks_envelope_range_is_the_codes():
    """docs/steering_benchmark.md gives the distance from the origin to the envelope (the largest momentum
    the array holds on the ray) over all directions: smallest along a gimbal axis (the bottom of a dimple),
    largest along z."""
    from cmgphysics.envelope import radial_extent
    arr = pyramid(1.0)
    low = min(radial_extent(arr, s * g) for g in arr.axes.T for s in (1, -1))
    high = radial_extent(arr, [0.0, 0.0, 1.0])
    rng = np.random.default_rng(11)
    for u in rng.standard_normal((200, 3)):
        assert low - 1e-9 <= radial_extent(arr, u) <= high + 1e-9
    text = (ROOT / "docs" / "steering_benchmark.md").read_text()
    assert f"its distance from the origin is {low:.2f}-{high:.2f} N.m.s" in " ".join(text.split())


def test_the_docs_state_each_sweeps_run_count_as_runs_x_grid_points():
    """Every `cmgsim sweep sweeps/X.toml` in docs/ and the README carries its count as the CLI says it,
    'N runs (runs = R draws x G grid points)', and that is the file's runs x grid points."""
    import re
    import tomllib
    from orchestrator.sweep_file import count_text
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    seen = 0
    for page in pages:
        for line in page.read_text().splitlines():
            m = re.match(r"\s+cmgsim sweep (sweeps/\S+\.toml)\b(.*)", line)
            if not m:
                continue
            data = tomllib.loads((ROOT / m.group(1)).read_text())
            runs = data.get("runs", 1)
            grid = math.prod(len(v["grid"]) for v in data.get("vary", {}).values() if "grid" in v)
            said = "# " + count_text(runs, grid)
            assert said in m.group(2), f"{page.name}: {line.strip()!r} should say {said!r}"
            seen += 1
    assert seen >= 10


def test_settling_time_definition():
    t = np.arange(6.0)
    deg = math.radians(1.0)
    assert settling_time(t, np.array([5, 3, 2, 0.5, 0.2, 0.1]) * deg) == 3.0
    assert settling_time(t, np.array([0.5, 3, 0.2, 0.5, 0.2, 0.1]) * deg) == 2.0   # the last exit counts
    assert settling_time(t, np.full(6, 0.5 * deg)) == 0.0
    assert settling_time(t, np.array([5, 3, 2, 0.5, 0.2, 2]) * deg) is None          # not settled at the end
    assert settling_time(t, np.array([5, 3, 2, 0.5, np.nan, 0.1]) * deg) == 5.0


# ------------------------------------------------------------------ schedulers and resume

def test_two_workers_give_the_rows_of_one(one_worker, small, fmu_dir, tmp_path):
    res = run_sweep(small, tmp_path, workers=2, fmu_dir=fmu_dir)
    assert res.ran == 8 and res.complete
    rows = by_id(tmp_path)
    same_rows(rows, one_worker)
    for r in rows.values():
        assert "steering.law" not in r             # the varied law is `law`, not repeated
        assert r["outcome"] in ("ok", "internal_singularity", "saturation", "stalled")
        assert 0 < float(r["min_m"]) and float(r["max_h"]) < 1.5 + 0.02          # 1.5 s of 1 N.m at most
    # seed 7, draw 3: the pseudoinverse meets an internal singular point within the 1.5 s; the scaled
    # null motion law (C = 1.43) does not, but passes the gimbal-rate limit and misses the request by
    # more than 10 % for a moment (t = 1.1-1.3 s)
    assert rows[6]["outcome"] == "internal_singularity" and rows[7]["outcome"] == "ok"
    assert 1.0 < float(rows[7]["t_first_err_gt_10pct"]) < 1.2 and 0 < float(rows[7]["time_err_gt_10pct_total"]) < 0.3
    assert float(rows[6]["hu_at_first_singular"]) < INTERNAL_FRACTION * float(rows[6]["envelope_at_first_singular"])


def test_dask_cluster_gives_the_rows_of_the_process_pool(one_worker, small, fmu_dir, tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as cluster:
        res = run_sweep(small, tmp_path, scheduler=cluster.scheduler_address, fmu_dir=fmu_dir)
    assert res.ran == 8 and res.failed == 0 and res.complete
    same_rows(by_id(tmp_path), one_worker)

# ------------------------------------------------------------------ workers that share no disk with the client

def test_a_sweep_started_before_any_worker_joins_runs_when_one_does(one_worker, small, fmu_dir, tmp_path):
    """As on a cluster that grows from zero workers on demand: the files go to the worker that joins."""
    import threading
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=0, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as cluster:
        later = threading.Timer(3.0, cluster.scale, [1])
        later.start()
        try:
            res = run_sweep(small, tmp_path, scheduler=cluster.scheduler_address, fmu_dir=fmu_dir)
        finally:
            later.cancel()
    assert res.ran == 8 and res.failed == 0 and res.complete
    same_rows(by_id(tmp_path), one_worker)


def test_a_run_spec_names_its_files_by_content(small, fmu_dir, tmp_path):
    """A spec carries the digests of the scenario and of each instance's FMU, no path and no bytes; the
    bundle a worker is sent holds each file once, an .fmu path of the scenario's own included."""
    import pickle
    import shutil
    from orchestrator.content import digest, sweep_content
    specs, files = sweep_runs(load_sweep(small, fmu_dir), fmu_dir)
    fmus = {"steering": digest((fmu_dir / "SteeringLaw.fmu").read_bytes()),
            "cmg": digest((fmu_dir / "CmgArray.fmu").read_bytes())}
    for s in specs:
        assert (s["scenario"], s["fmus"]) == (digest(SIM1.read_bytes()), fmus)
        assert str(SIM1) not in repr(s) and str(fmu_dir) not in repr(s)
        assert len(pickle.dumps(s)) < 2000
    assert files == {digest(SIM1.read_bytes()): SIM1, fmus["cmg"]: (fmu_dir / "CmgArray.fmu").resolve(),
                     fmus["steering"]: (fmu_dir / "SteeringLaw.fmu").resolve()}
    # a scenario naming an .fmu file (relative to itself) ships that file; the same bytes are sent once
    shutil.copy(fmu_dir / "CmgArray.fmu", tmp_path / "my_array.fmu")
    scen = write(tmp_path, SIM1.read_text().replace('cmg = "CmgArray"', 'cmg = "my_array.fmu"\nother = "CmgArray"'),
                 "scen.toml")
    content = sweep_content(scen, fmu_dir)
    assert content.fmus == {"steering": fmus["steering"], "cmg": fmus["cmg"], "other": fmus["cmg"]}
    bundle = content.bundle()
    assert sorted(name for name, _ in bundle.values()) == sorted(str(f.resolve()) for f in (
        fmu_dir / "SteeringLaw.fmu", tmp_path / "my_array.fmu", scen))
    assert all(digest(data) == h for h, (_, data) in bundle.items())
    assert sum(len(data) for _, data in bundle.values()) > 500 * len(pickle.dumps(specs[0]))


def test_a_worker_writes_each_file_once_and_refuses_bytes_that_do_not_match():
    from orchestrator.content import digest, materialize, written
    data = b"description = 'materialize test'\n" + str(id(object())).encode()
    h = digest(data)
    first = materialize({h: ("scen.toml", data)})
    path = first[h]
    assert path.name == "scen.toml" and path.parent.name == h and path.read_bytes() == data
    before = path.stat()
    assert materialize({h: ("scen.toml", data)}) == first
    after = path.stat()
    assert (after.st_ino, after.st_mtime_ns) == (before.st_ino, before.st_mtime_ns)      # not written again
    assert written()[h] == str(path)
    with pytest.raises(RuntimeError, match=r"other.toml: its bytes do not match the digest it was sent with"):
        materialize({digest(data + b"x"): ("other.toml", data)})


def test_a_worker_with_another_cmgsim_stops_the_sweep(small, fmu_dir, tmp_path, monkeypatch):
    """The client's sources made to differ from the worker's (an in-process worker, which imports the
    real ones): the run is refused on the worker and the sweep stops, naming the worker."""
    distributed = pytest.importorskip("dask.distributed")
    import orchestrator.sweep as sweep
    monkeypatch.setattr(sweep, "code_digest", lambda: "0" * 64)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None,
                                  silence_logs=40) as cluster, distributed.Client(cluster) as client:
        with pytest.raises(SweepError, match=r"^the cmgsim of the worker on .+ is not the one that started the "
                                             r"sweep: install cmgsim on every worker from the same sources"):
            run_sweep(small, tmp_path, scheduler=client, fmu_dir=fmu_dir)
    assert by_id(tmp_path) == {}


def _unshare_problem() -> str | None:
    """Why a mount namespace cannot be made here (None: it can)."""
    import shutil
    import subprocess
    if shutil.which("unshare") is None or shutil.which("mount") is None:
        return "no unshare or mount command (util-linux)"
    r = subprocess.run(["unshare", "--mount", "true"], capture_output=True, text=True)
    return None if r.returncode == 0 else f"`unshare --mount` is not permitted here (it needs root): {r.stderr.strip()}"


@pytest.fixture(scope="module")
def isolated_workers(tmp_path_factory):
    """(a Client, the workers' venv, their temporary folder): a `dask worker` with two worker processes in
    a mount namespace of its own, where the client's folders (this repository, its venv, pytest's
    temporary folders with the sweep file, the FMUs and OUT) are covered by empty tmpfs mounts.  Its
    environment lies outside them: a venv with cmgsim installed from a wheel built from this repository,
    the client venv's site-packages bound in read-only for the dependencies (numpy, fmpy, dask; a .pth
    line puts them after the venv's own, and .pth files in them are not read, so no editable install of
    cmgsim there is found)."""
    problem = _unshare_problem()
    if problem:
        pytest.skip(problem)
    distributed = pytest.importorskip("dask.distributed")
    import os
    import shutil
    import signal
    import subprocess
    import sys
    import sysconfig
    import tempfile
    env_dir = Path(tempfile.mkdtemp(prefix="cmgsim-worker-env-")).resolve()
    hidden = [ROOT.resolve(), Path(sys.prefix).resolve(), tmp_path_factory.getbasetemp().resolve()]
    assert not any(env_dir.is_relative_to(d) for d in hidden), env_dir
    proc = cluster = client = None
    try:
        src = env_dir / "src"
        shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".git", ".venv", "build", "out", "__pycache__",
                                                                 "*.egg-info", ".pytest_cache", ".hypothesis"))
        r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", env_dir / "dist", src],
                           capture_output=True, text=True, timeout=900)
        assert r.returncode == 0, f"pip wheel of cmgsim failed:\n{r.stdout}\n{r.stderr}"
        wheel = next((env_dir / "dist").glob("cmgsim-*.whl"))
        venv = env_dir / "venv"
        subprocess.run([sys._base_executable, "-m", "venv", "--without-pip", venv], check=True)
        python = venv / "bin" / "python"
        purelib = Path(subprocess.run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                      capture_output=True, text=True, check=True).stdout.strip())
        subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-index", "--target", purelib,
                        wheel], check=True, capture_output=True)
        deps = venv / "client-deps"
        deps.mkdir()
        (purelib / "client-deps.pth").write_text(f"{deps}\n")
        work = env_dir / "tmp"
        work.mkdir()
        cluster = distributed.LocalCluster(n_workers=0, dashboard_address=None, silence_logs=40)
        covers = "\n".join(f'if [ -d "{d}" ]; then mount -t tmpfs -o size=1m none "{d}"; fi' for d in hidden)
        script = f"""set -e
mount --bind "{sysconfig.get_paths()['purelib']}" "{deps}"
mount -o remount,bind,ro "{deps}"
{covers}
cd "{work}"
exec "{python}" -m distributed.cli.dask_worker {cluster.scheduler_address} --nworkers 2 --nthreads 1 \\
    --no-dashboard --local-directory "{work}" --name isolated
"""
        env = {"PATH": "/usr/sbin:/usr/bin:/sbin:/bin", "HOME": str(work), "TMPDIR": str(work),
               "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
        proc = subprocess.Popen(["unshare", "--mount", "bash", "-c", script], env=env, start_new_session=True,
                                stdout=subprocess.DEVNULL, stderr=open(env_dir / "worker.log", "w"))
        client = distributed.Client(cluster)
        try:
            client.wait_for_workers(2, timeout=120)
        except TimeoutError:
            pytest.fail(f"the isolated workers did not start:\n{(env_dir / 'worker.log').read_text()[-3000:]}")
        yield client, venv, work
    finally:
        if client is not None:
            client.close()
        if proc is not None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
        if cluster is not None:
            cluster.close()
        shutil.rmtree(env_dir, ignore_errors=True)


def test_workers_that_cannot_see_the_clients_disk_give_the_rows_of_the_process_pool(
        isolated_workers, one_worker, small, fmu_dir, tmp_path):
    import os
    from orchestrator.content import sweep_content
    client, venv, work = isolated_workers
    # the hiding works: no worker sees the scenario, the sweep file or an FMU of the client's
    for path in (SIM1, small, fmu_dir / "CmgArray.fmu"):
        assert path.is_file()
        assert set(client.run(os.path.exists, str(path)).values()) == {False}, path
        with pytest.raises(FileNotFoundError):
            client.submit(open, str(path), "rb", pure=False).result()
    origins = client.run(eval, "__import__('orchestrator').__file__")
    assert len(origins) == 2 and all(Path(o).is_relative_to(venv) for o in origins.values()), origins
    res = run_sweep(small, tmp_path, scheduler=client, fmu_dir=fmu_dir)
    assert res.ran == 8 and res.failed == 0 and res.complete
    # the workers' OpenBLAS, in their own mount namespace, picks other kernels than the client's (there
    # np.dot([0.1, 0.2, 0.3], [0.3, 0.2, 0.7]) is 0.27999999999999997, here 0.28): the scoring's
    # numpy linear algebra to a tolerance, every other column (the co-simulation's) exactly
    same_rows(by_id(tmp_path), one_worker, LINALG_RTOL)
    assert not any(p.name.startswith("cmgsim-run-") for p in tmp_path.rglob("*"))     # no scratch on the client
    # the files reached each worker once: one transfer at most (none for the worker that holds them)
    transfers = client.run(eval, "[w.state.transfer_incoming_count_total for w in __import__('distributed').Worker."
                                 "_instances]")      # (the one Worker of each worker process)
    assert all(len(t) == 1 for t in transfers.values()), transfers
    transfers = {w: t[0] for w, t in transfers.items()}
    assert sorted(transfers.values()) in ([0, 0], [0, 1]), transfers
    # a worker that ran runs wrote the scenario and the two FMUs once, by digest, into its own folder
    content = sweep_content(SIM1, tmp_path / "fmus")
    held = [files for files in client.run(eval, "__import__('orchestrator.content').content.written()").values()
            if files]
    assert held
    for files in held:
        assert set(files) == {content.scenario, *content.fmus.values()}
        assert all(Path(p).is_relative_to(work) and Path(p).parent.name == h for h, p in files.items())
    # a failed run's message names the scenario as the client knows it, not the worker's copy
    bad = write(tmp_path, f'scenario = "{SIM1}"\n[experiment]\nstop_time = 0.1\n[vary]\n'
                          f'"steering.rate_norm_max" = {{grid = [-1.0]}}\n', "bad.toml")
    for out, kw in (("bad_dask", {"scheduler": client}), ("bad_pool", {"workers": 1})):
        assert run_sweep(bad, tmp_path / out, fmu_dir=fmu_dir, **kw).failed == 1
    failed = by_id(tmp_path / "bad_dask")[0]["outcome"]
    assert failed == by_id(tmp_path / "bad_pool")[0]["outcome"]
    assert failed.startswith(f"failed: {SIM1}") and "rate_norm_max" in failed


@pytest.mark.parametrize("signame", ["SIGKILL", "SIGTERM"])
def test_a_worker_killed_mid_sweep_loses_no_run(signame, one_worker, small, fmu_dir, tmp_path):
    """SIGKILL to a worker (as a crash inside an FMU would end it) or SIGTERM to it alone (the sweep
    is not stopped): the run in flight is run again in a new worker."""
    import multiprocessing
    import os
    import signal
    import threading
    import time
    killed = []

    def killer():
        deadline = time.monotonic() + 120
        while not killed and time.monotonic() < deadline:
            p = tmp_path / "runs.csv"
            if p.is_file() and p.read_text().count("\n") >= 3:            # header and two rows
                kids = [c for c in multiprocessing.active_children()     # the sweep's own workers only,
                        if c.pid and c.name == "cmgsim-sweep-worker"]     # not a Dask process of another test
                if kids:
                    os.kill(kids[0].pid, getattr(signal, signame))
                    killed.append(kids[0].pid)
            time.sleep(0.02)

    t = threading.Thread(target=killer)
    t.start()
    try:
        res = run_sweep(small, tmp_path, workers=2, fmu_dir=fmu_dir)
    finally:
        killed.append(None)
        t.join()
    assert killed[0] is not None
    assert res.ran == 8 and res.failed == 0 and res.complete
    same_rows(by_id(tmp_path), one_worker)


def test_a_step_that_does_not_divide_the_run_is_blamed_on_the_sweep_file(fmu_dir, tmp_path):
    p = write(tmp_path, f'scenario = "{SIM1}"\n[experiment]\nstep = 0.3\n')
    with pytest.raises(SweepError, match=r"run 0 .*: \[experiment\] step = 0\.3 does not divide the run from 0 to 4"):
        load_sweep(p, fmu_dir)


def test_a_negative_limit_and_a_resume_with_nothing_to_resume_are_refused(small, fmu_dir, tmp_path):
    with pytest.raises(SweepError, match=r"^--limit -3: the number of runs to run must be >= 0$"):
        run_sweep(small, tmp_path / "a", limit=-3, fmu_dir=fmu_dir)
    (tmp_path / "empty").mkdir()
    for folder in (tmp_path / "empty", tmp_path / "none"):
        with pytest.raises(SweepError, match=r"nothing to resume \(no runs.csv\); leave out --resume"):
            run_sweep(small, folder, resume=True, fmu_dir=fmu_dir)
    assert not any((tmp_path / "empty").iterdir()) and not (tmp_path / "none").exists()
    assert not (tmp_path / "a").exists()


def test_resume_keeps_finished_rows_and_completes_the_rest(one_worker, small, fmu_dir, tmp_path):
    first = run_sweep(small, tmp_path, workers=2, limit=3, fmu_dir=fmu_dir)
    assert (first.ran, first.complete) == (3, False)
    kept = by_id(tmp_path)
    assert len(kept) == 3
    # an interruption in the middle of writing a row: a cut-off last line
    with open(tmp_path / "runs.csv", "a") as fh:
        fh.write("7,3,4,4,0.12")
    with pytest.raises(SweepError, match="pass --resume"):
        run_sweep(small, tmp_path, workers=2, fmu_dir=fmu_dir)
    second = run_sweep(small, tmp_path, workers=2, resume=True, fmu_dir=fmu_dir)
    assert (second.skipped, second.ran, second.complete) == (3, 5, True)
    rows = by_id(tmp_path)
    same_rows(rows, one_worker)
    for k, r in kept.items():
        assert rows[k]["wall_time_s"] == r["wall_time_s"]      # not run again
    text = (tmp_path / "runs.csv").read_text()
    assert text.count("\n") == 9 and "0.12\n" not in text.replace(",0.12", "")
    # nothing left: resume again runs nothing
    assert run_sweep(small, tmp_path, resume=True, fmu_dir=fmu_dir).ran == 0
    # a row that says failed is finished too, unless retry_failed runs it again
    text = (tmp_path / "runs.csv").read_text().splitlines()
    k = next(i for i, line in enumerate(text) if line.startswith("5,"))
    cells = next(csv.reader([text[k]]))
    header = text[0].split(",")
    cells[header.index("outcome")] = "failed: an FMU crashed, say"
    line = io.StringIO()
    csv.writer(line, lineterminator="").writerow(cells)
    text[k] = line.getvalue()
    (tmp_path / "runs.csv").write_text("\n".join(text) + "\n")
    assert run_sweep(small, tmp_path, resume=True, fmu_dir=fmu_dir).ran == 0
    again = run_sweep(small, tmp_path, resume=True, retry_failed=True, fmu_dir=fmu_dir)
    assert (again.skipped, again.ran, again.complete) == (7, 1, True)
    same_rows(by_id(tmp_path), one_worker)
    # a changed sweep file cannot continue these rows
    changed = write(small.parent, SMALL.replace("low = 0.5", "low = 0.6"), "changed.toml")
    with pytest.raises(SweepError, match="cannot resume: the sweep file"):
        run_sweep(changed, tmp_path, resume=True, fmu_dir=fmu_dir)


# ------------------------------------------------------------------ report

def _runs_csv(folder: Path, rows: list[dict]):
    cols = ["run_id", "draw", "law", "outcome", "min_m_rel", "t_first_singular", "h_at_first_singular",
            "hu_at_first_singular", "envelope_at_first_singular", "t_torque_lost", "torque_lost_time", "max_h",
            "max_h_frac", "final_att_error", "settling_time", "wall_time_s"]   # an older sweep's columns
    with open(folder / "runs.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, cols, lineterminator="\n")
        w.writeheader()
        for k, r in enumerate(rows):
            w.writerow({"run_id": k, "draw": k, "wall_time_s": 0.5, **r})


def test_report_table_has_the_right_fractions_and_medians(tmp_path):
    I, S, O, L = "internal_singularity", "saturation", "ok", "stalled"
    rows = (
        # law 0: 3 internal, 1 saturation
        [{"law": 0, "outcome": I, "min_m_rel": 1e-3, "t_first_singular": t, "h_at_first_singular": h,
          "hu_at_first_singular": h, "envelope_at_first_singular": 3.2, "max_h": h, "max_h_frac": h / 3.2}
         for t, h in ((1.0, 1.1), (1.2, 1.2), (1.4, 1.6))]
        + [{"law": 0, "outcome": S, "min_m_rel": 0.01, "t_first_singular": 3.2, "h_at_first_singular": 3.2,
            "hu_at_first_singular": 3.2, "envelope_at_first_singular": 3.2, "max_h": 3.2, "max_h_frac": 1.0}]
        # law 4: 2 saturation, 1 never singular, 1 failed
        + [{"law": 4, "outcome": S, "min_m_rel": 0.02, "t_first_singular": 3.1, "h_at_first_singular": 3.1,
            "hu_at_first_singular": 3.1, "envelope_at_first_singular": 3.15, "max_h": 3.1, "max_h_frac": 0.984}
           for _ in range(2)]
        + [{"law": 4, "outcome": O, "min_m_rel": 0.3, "max_h": 2.5, "max_h_frac": 0.8},
           {"law": 4, "outcome": "failed: FMU steering failed"}]
        # law 3: stalled twice, 1 internal
        + [{"law": 3, "outcome": L, "min_m_rel": 1.0, "t_torque_lost": 0.4, "torque_lost_time": 3.6, "max_h": 0.7,
            "max_h_frac": 0.2}] * 2
        + [{"law": 3, "outcome": I, "min_m_rel": 0.01, "t_first_singular": 1.2, "h_at_first_singular": 1.15,
            "hu_at_first_singular": 1.1, "envelope_at_first_singular": 3.15, "t_torque_lost": 1.1,
            "torque_lost_time": 2.9, "max_h": 1.15, "max_h_frac": 0.37}]
    )
    _runs_csv(tmp_path, rows)
    stats = {s.law: s for s in law_stats(load_runs(tmp_path))}
    s0, s4 = stats[0], stats[4]
    assert (s0.runs, s0.failed, s0.internal, s0.saturation, s0.stalled, s0.clear) == (4, 0, 3, 1, 0, 0)
    assert s0.fraction(s0.internal) == 0.75
    assert s0.far == 3                                   # max |h| / envelope 0.34, 0.38, 0.5 (and 1.0)
    assert s0.median_max_h == pytest.approx(np.median([1.1, 1.2, 1.6, 3.2]))
    assert s0.median_t_first_singular == pytest.approx(1.3)
    assert (s4.runs, s4.failed, s4.completed, s4.internal, s4.saturation, s4.stalled, s4.clear) == (4, 1, 3, 0, 2, 0, 1)
    assert s4.fraction(s4.saturation) == pytest.approx(2 / 3)
    assert s4.median_max_h == pytest.approx(3.1) and s4.median_t_first_singular == pytest.approx(3.1)
    assert s4.median_settling_time is None and s4.closed_loop == 0
    s3 = stats[3]
    assert (s3.internal, s3.stalled, s3.clear) == (1, 2, 0) and s3.median_max_h == pytest.approx(0.7)
    assert s3.median_time_err_total == pytest.approx(3.6)   # read under its old name

    table, figures = write_report(tmp_path)
    lines = table.splitlines()
    row0 = next(x for x in lines if x.startswith("| 0 pseudoinverse"))
    row4 = next(x for x in lines if x.startswith("| 4 scaled_null_motion"))
    row3 = next(x for x in lines if x.startswith("| 3 extended_jacobian"))
    assert [x.startswith("| 0 ") for x in lines[2:]] == [True, False, False]      # in law order
    # fractions with their 95 % Wilson intervals (3/4: 0.301-0.954, 1/3: 0.061-0.792, by hand)
    assert ("| 0.750 (3/4; 0.301-0.954) | 0.250 (1/4; 0.046-0.699) | 0.000 (0/4; 0.000-0.490) | "
            "0.000 (0/4; 0.000-0.490) | 0 | 0.750 (3/4; 0.301-0.954) | 1.400 |") in row0
    assert "| 0.333 (1/3; 0.061-0.792) | 0.000 (0/3; 0.000-0.561) | 0.667 (2/3; 0.208-0.939) |" in row3
    assert "| 0.000 (0/3; 0.000-0.561) | 0.667 (2/3; 0.208-0.939) | 0.000 (0/3; 0.000-0.561) |" in row4
    assert "settling" not in lines[0]                                   # open loop: no settling column
    assert table in (tmp_path / "report.md").read_text()
    for p in figures:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000
    _, svgs = write_report(tmp_path, FigureFormat("svg"))       # `cmgsim report --format svg`
    assert [p.with_suffix(".png") for p in svgs] == figures
    assert all(p.read_bytes().startswith(b"<?xml") for p in svgs)


def test_report_settling_column_for_closed_loop_rows(tmp_path):
    rows = [{"law": 4, "outcome": "ok", "min_m_rel": 0.9, "max_h": 2.0, "max_h_frac": 0.5, "final_att_error": e,
             "settling_time": s} for e, s in ((1e-5, 28.0), (1e-5, 30.0), (0.1, ""))]
    _runs_csv(tmp_path, rows)
    table = markdown_table(law_stats(load_runs(tmp_path)))
    assert "median settling time" in table and "| 29.00 s (2/3) |" in table


def _scored_csv(folder: Path, rows: list[dict]):
    """A runs.csv of today's columns (orchestrator.columns), one varied value ``steering.C``."""
    from orchestrator.columns import OUTCOME_COLUMNS
    cols = ["run_id", "draw", "law", "steering.C"] + OUTCOME_COLUMNS
    with open(folder / "runs.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, cols, lineterminator="\n")
        w.writeheader()
        for k, r in enumerate(rows):
            w.writerow({"run_id": k, "wall_time_s": 0.5, **r})


def test_wilson_interval_and_exact_mcnemar():
    from scipy.stats import binomtest
    from orchestrator.report import mcnemar_exact, wilson_interval
    lo, hi = wilson_interval(3, 4)          # by hand: (0.75 + 1.96^2/8 -+ 1.96 sqrt(3/64 + 1.96^2/64)) / (1 + 1.96^2/4)
    assert (lo, hi) == (pytest.approx(0.30064, abs=1e-5), pytest.approx(0.95441, abs=1e-5))
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(0, 10)[1] == pytest.approx(0.27753, abs=1e-5)
    assert wilson_interval(10, 10)[1] == pytest.approx(1.0, abs=1e-15) and wilson_interval(0, 0) is None
    assert mcnemar_exact(0, 6) == pytest.approx(2 / 64)       # both tails of 6 discordant pairs
    assert mcnemar_exact(0, 0) == 1.0 and mcnemar_exact(3, 3) == 1.0
    for b, c in ((1, 9), (7, 2), (30, 12), (0, 1), (50, 50)):
        assert mcnemar_exact(b, c) == pytest.approx(binomtest(b, b + c, 0.5).pvalue, rel=1e-12)


def test_report_scores_goal_fraction_and_paired_comparison(tmp_path):
    """Laws 0 and 97 (a code the report knows no name for) on the same ten draws: law 97 meets the
    goal in 8, law 0 in 2, both in 2; a third law ran only draw 0."""
    rows = []
    for d in range(10):
        c = 1.0 + d / 10
        g0, g97 = d < 2, d < 8
        rows.append({"law": 0, "draw": d, "steering.C": c, "outcome": "internal_singularity" if not g0 else "saturation",
                     "goal_met": int(g0), "t_reach_95": 3.0 if g0 else None, "time_err_gt_10pct": 0.1 * d,
                     "n_encounters": 1, "n_internal": int(not g0), "n_elliptic": int(not g0),
                     "n_saturation": int(g0), "trapped": "saturation" if g0 else "elliptic",
                     "torque_err_rms": 0.05, "envelope_reached": 0.4})
        rows.append({"law": 97, "draw": d, "steering.C": c, "outcome": "saturation", "goal_met": int(g97),
                     "t_reach_95": 2.5, "time_err_gt_10pct": 0.3 if g97 else 1.0, "n_encounters": 2,
                     "n_internal": 1, "n_hyperbolic": 1, "n_saturation": 1, "trapped": "saturation",
                     "torque_err_rms": 0.02, "envelope_reached": 0.99})
    rows.append({"law": 5, "draw": 0, "steering.C": 1.0, "outcome": "ok", "goal_met": 1})
    rows.append({"law": 5, "draw": 1, "steering.C": 1.0, "outcome": "failed: x"})   # C differs from draw 1's
    _scored_csv(tmp_path, rows)
    from orchestrator.report import paired_goal, score_stats
    runs = load_runs(tmp_path)
    st = {s.law: s for s in score_stats(runs)}
    s0, s97 = st[0], st[97]
    assert (s0.completed, s0.scored, s0.goal, s0.internal_runs, s0.trapped_internal) == (10, 10, 2, 8, 8)
    assert s0.classes == {"saturation": 2, "elliptic": 8, "hyperbolic": 0, "degenerate": 0}
    assert s0.median_time_err == pytest.approx(0.45) and s0.p95_time_err == pytest.approx(0.855)  # 0, 0.1, ..., 0.9
    assert (s97.goal, s97.internal_runs, s97.trapped_internal) == (8, 10, 0) and s97.classes["hyperbolic"] == 10
    assert s97.median_envelope_reached == pytest.approx(0.99) and s97.median_t_reach_95 == pytest.approx(2.5)
    pairs = {(p.law_a, p.law_b): p for p in paired_goal(runs)}
    p = pairs[(0, 97)]
    assert (p.pairs, p.a_only, p.b_only) == (10, 0, 6) and p.p == pytest.approx(2 / 64)
    assert (pairs[(0, 5)].pairs, pairs[(5, 97)].pairs) == (1, 1)       # only draw 0 in common
    write_report(tmp_path)
    text = (tmp_path / "report.md").read_text()
    assert "| 0 pseudoinverse | 97 law 97 | 10 | 0 | 6 | 0.0312 |" in text
    assert "| 97 law 97 | 0.800 (8/10; 0.490-0.943) |" in text
    assert "| `time_err_gt_10pct` | s | time with e > 0.1 before the first saturation encounter" in text


def test_every_column_is_defined_once_with_its_thresholds(fmu_dir, tmp_path):
    from orchestrator.columns import (COLUMNS, LEADING_COLUMNS, OUTCOME_COLUMNS, RENAMED, SLEW_COLUMNS, VARIED,
                                      definitions, definitions_markdown)
    names = [c.name for c in COLUMNS]
    from orchestrator.columns import SWITCH, SWITCH_DRAW
    assert len(set(names)) == len(names) == (len(LEADING_COLUMNS) + 1 + len(SWITCH_DRAW) + len(SLEW_COLUMNS)
                                             + len(OUTCOME_COLUMNS) + len(SWITCH))
    text = definitions()
    assert all("{" not in d and "}" not in d and u for u, d in text.values())
    assert "m_rel < 0.05" in text["n_encounters"][1] and "0.95" in text["t_reach_95"][1]
    assert text["t_first_err_gt_10pct"][0] == text["time_err_gt_10pct_total"][0] == "s"
    assert definitions_markdown().count("\n") == len(COLUMNS) + 2
    # the old names map onto present ones, and no present column keeps an old name
    assert set(RENAMED.values()) <= set(names) and not set(RENAMED) & set(names)
    # a row has exactly these outcome columns; every column of a sweep with a varied law is defined,
    # the law once
    sweep = write(tmp_path, f'scenario = "{SIM1}"\n[experiment]\nstop_time = 0.2\n'
                            f'[vary]\n"steering.law" = {{grid = [0, 4]}}\n"steering.C" = {{grid = [1.0, 2.0]}}\n')
    sw = load_sweep(sweep, fmu_dir)
    assert sw.columns == LEADING_COLUMNS + ["steering.C"] + OUTCOME_COLUMNS
    assert sw.count_text == "4 runs (runs = 1 draw x 4 grid points)"
    specs, files = sweep_runs(sw, fmu_dir)
    row = run_one(specs[0], files)
    assert [k for k in row if k in OUTCOME_COLUMNS] == OUTCOME_COLUMNS
    assert row["outcome"] == "ok" and row["n_encounters"] == 0 and row["first_encounter_class"] is None
    assert VARIED.name.startswith("<instance>.")


def test_the_docs_column_table_is_the_generated_one():
    from orchestrator.columns import DOC_END, DOC_START, definitions_markdown
    from orchestrator.describe import generated_block
    block = generated_block((ROOT / "docs" / "sweeps.md").read_text(), DOC_START, DOC_END)
    assert block == definitions_markdown(), "run `cmgsim describe --columns-doc docs/sweeps.md`"


def test_describe_columns_doc_rewrites_the_column_table(tmp_path, capsys):
    from orchestrator.columns import DOC_END, DOC_START, definitions_markdown
    from orchestrator.describe import generated_block
    from orchestrator.errors import UsageError
    page = tmp_path / "page.md"
    page.write_text(f"# Columns\n\n{DOC_START}\n| stale |\n{DOC_END}\nafter\n")
    args = parser().parse_args(["describe", "--columns-doc", str(page)])
    assert args.func(args) == 0 and "updated" in capsys.readouterr().out
    text = page.read_text()
    assert generated_block(text, DOC_START, DOC_END) == definitions_markdown() and text.endswith(f"{DOC_END}\nafter\n")
    assert args.func(args) == 0 and "already up to date" in capsys.readouterr().out
    page.write_text("no block here\n")
    with pytest.raises(UsageError, match="has no <!-- runs-csv-columns:start"):
        args.func(args)


def _as_older_version(path: Path):
    """Rewrite a runs.csv as an earlier cmgsim wrote it: the law repeated as steering.law after `law`,
    and the two torque-error columns under their old names."""
    from orchestrator.columns import RENAMED
    old = {v: k for k, v in RENAMED.items()}
    lines = list(csv.reader(path.read_text().splitlines()))
    k = lines[0].index("law")
    out = [[*line[:k + 1], "steering.law" if i == 0 else line[k], *line[k + 1:]] for i, line in enumerate(lines)]
    out[0] = [old.get(c, c) for c in out[0]]
    with open(path, "w", newline="") as fh:
        csv.writer(fh, lineterminator="\n").writerows(out)


def test_an_older_runs_csv_is_reported_and_resumed_under_todays_names(one_worker, small, fmu_dir, tmp_path):
    first = run_sweep(small, tmp_path, workers=1, limit=3, fmu_dir=fmu_dir)
    assert first.ran == 3
    _as_older_version(tmp_path / "runs.csv")
    assert "t_torque_lost" in (tmp_path / "runs.csv").read_text().splitlines()[0]
    report_rows = load_runs(tmp_path)
    assert all("steering.law" not in r and "t_first_err_gt_10pct" in r for r in report_rows)
    assert [r["time_err_gt_10pct_total"] for r in report_rows] == \
        [float(one_worker[r["run_id"]]["time_err_gt_10pct_total"]) for r in report_rows]
    again = run_sweep(small, tmp_path, workers=1, resume=True, fmu_dir=fmu_dir)
    assert (again.skipped, again.ran, again.complete) == (3, 5, True)
    same_rows(by_id(tmp_path), one_worker)
    assert (tmp_path / "runs.csv").read_text().splitlines()[0] == ",".join(load_sweep(small, fmu_dir).columns)
    # a column this sweep does not write is refused, named
    text = (tmp_path / "runs.csv").read_text().splitlines()
    (tmp_path / "runs.csv").write_text("\n".join([text[0] + ",steering.extra"] + [x + ",1" for x in text[1:]]) + "\n")
    with pytest.raises(SweepError, match="cannot resume: it has column 'steering.extra', which this sweep does not"):
        run_sweep(small, tmp_path, workers=1, resume=True, fmu_dir=fmu_dir)


def test_zero_momentum_draws(fmu_dir, tmp_path):
    """Uniform angles moved onto h = 0 with the base's geometry (here a sweep's skew angle of 0.8 rad),
    the same for a draw index whatever the number of runs."""
    from cmgphysics.kinematics import pyramid
    text = f"""scenario = "{SIM1}"
runs = 40
seed = 2
[parameters]
"cmg.skew_angle" = 0.8
"steering.skew_angle" = 0.8
[vary]
"cmg.gimbal_angle0" = {{distribution = "zero_momentum"}}
"""
    specs, _ = sweep_runs(load_sweep(write(tmp_path, text), fmu_dir), fmu_dir)
    sigma = np.array([[s["values"][f"cmg.gimbal_angle0[{i}]"] for i in range(1, 5)] for s in specs])
    arr = pyramid(1.0, np.rad2deg(0.8))
    assert max(np.linalg.norm(arr.momentum(x)) for x in sigma) < 1e-9
    # with another skew most are not (opposite pairs, sigma_i = sigma_{i+2} + pi, cancel at any skew)
    assert np.median([np.linalg.norm(pyramid(1.0).momentum(x)) for x in sigma]) > 1e-2
    assert np.all((-np.pi <= sigma) & (sigma < np.pi)) and np.all(sigma.std(axis=0) > 1.0)   # spread out
    assert specs[0]["overrides"][-1] == ("cmg.gimbal_angle0", list(sigma[0]))
    fewer, _ = sweep_runs(load_sweep(write(tmp_path, text.replace("runs = 40", "runs = 5"), "fewer.toml"), fmu_dir),
                          fmu_dir)
    assert [s["values"] for s in fewer] == [s["values"] for s in specs[:5]]
    with pytest.raises(SweepError, match="zero_momentum draws the initial gimbal angles of a CmgArray"):
        load_sweep(write(tmp_path, f'scenario = "{SIM1}"\nruns = 2\n[vary]\n"steering.C" = '
                                   f'{{distribution = "zero_momentum"}}\n', "bad.toml"), fmu_dir)
    with pytest.raises(SweepError, match="needs a fixed geometry, but cmg.skew_angle varies"):
        load_sweep(write(tmp_path, text.replace('[parameters]\n"cmg.skew_angle" = 0.8\n"steering.skew_angle" = 0.8\n', "") +
                         '"cmg.skew_angle" = {grid = [0.9, 1.0]}\n', "bad2.toml"), fmu_dir)


# ------------------------------------------------------------------ command line

def parser():
    from orchestrator.cli import build_parser
    return build_parser()


def test_the_commands_import_nothing_heavy():
    import subprocess
    import sys
    code = "import sys, orchestrator.cli, orchestrator.sweep, orchestrator.report; orchestrator.cli.build_parser(); " \
           "print(sorted({'numpy', 'cmgphysics', 'fmpy'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert out.stdout.strip() == "[]"          # `cmgsim --help` stays instant


def test_sweep_and_report_commands(small, fmu_dir, tmp_path, capsys):
    from orchestrator.errors import UsageError
    out = tmp_path / "out"
    args = parser().parse_args(["sweep", str(small), "--workers", "1", "--limit", "2", "--out", str(out),
                                "--fmus", str(fmu_dir)])
    assert args.func(args) == 0
    said = capsys.readouterr().out
    assert "8 runs (runs = 4 draws x 2 grid points); ran 2 in" in said and "2/8 done" in said and "--resume" in said
    assert len(by_id(out)) == 2
    with pytest.raises(UsageError, match="pass --resume"):
        args.func(args)
    args = parser().parse_args(["report", str(out)])
    assert args.func(args) == 0
    said = capsys.readouterr().out
    assert "| 0 pseudoinverse | 1 |" in said and (out / "report.md").is_file()
    assert (out / "min_m_hist.png").is_file() and (out / "h_vs_envelope.png").is_file()
    bad = write(tmp_path, f'scenario = "{SIM1}"\n[vary]\n"steering.nope" = {{grid = [1.0]}}\n', "bad.toml")
    args = parser().parse_args(["sweep", str(bad), "--out", str(tmp_path / "x"), "--fmus", str(fmu_dir)])
    with pytest.raises(UsageError, match="bad.toml:3: .*steering has no variable 'nope'"):
        args.func(args)
    args = parser().parse_args(["report", str(tmp_path / "nowhere")])
    with pytest.raises(UsageError, match="no such file"):
        args.func(args)
    args = parser().parse_args(["sweep", str(small), "--workers", "2", "--scheduler", "tcp://x:1"])
    with pytest.raises(UsageError, match="not both"):
        args.func(args)


def test_outcome_after_a_failure_uses_the_working_gimbals_envelope(fmu_dir, tmp_path):
    """Gimbal 1 fails at 5 s and the other three meet a singular configuration near 10.9 s
    (test_reliability): the support value there must be that of the three working gimbals shifted by
    the failed one's momentum, checked here against a brute-force maximum over their angles."""
    from orchestrator.results import column
    from orchestrator.outcome import outcome
    sig = {"time": [0.0, 5.0], "values": [[False] * 4, [True, False, False, False]]}
    res = run_scenario(ROOT / "scenarios" / "cmg_failure.toml", [], tmp_path / "run", fmu_dir=fmu_dir,
                       figures=False, compare_reference=False, stop_time=12.0,
                       inputs={"cmg.failed": sig, "steering.failed": sig})
    out = outcome(res.columns, res.data, res.summary)
    assert 10.0 < out["t_first_singular"] < 12.0
    i = int(np.flatnonzero(res.data[:, 0] == out["t_first_singular"])[0])
    sigma = column(res.columns, res.data, "cmg.gimbal_angle")[i]
    h = column(res.columns, res.data, "cmg.h")[i]
    arr = pyramid(1.15)          # cmg_failure.toml's wheels
    work = arr.subset([False, True, True, True])
    U, _, _ = np.linalg.svd(work.jacobian(sigma[1:]))
    u = U[:, -1] if U[:, -1] @ h >= 0 else -U[:, -1]
    grid = np.linspace(-np.pi, np.pi, 200001)
    best = sum(arr.w[k] * np.max(u @ arr.a[:, k:k + 1] * np.cos(grid) + u @ arr.b[:, k:k + 1] * np.sin(grid))
               for k in (1, 2, 3))
    h_failed = arr.w[0] * (arr.a[:, 0] * np.cos(sigma[0]) + arr.b[:, 0] * np.sin(sigma[0]))
    assert out["envelope_at_first_singular"] == pytest.approx(u @ h_failed + best, abs=1e-6)
    assert out["hu_at_first_singular"] == pytest.approx(u @ h, abs=1e-12)
    assert out["hu_at_first_singular"] <= out["envelope_at_first_singular"] + 1e-9
    assert out["max_h_frac"] <= 1.0 + 1e-6
    # the whole array's envelope would be another, larger one: the test tells them apart
    assert envelope_extent(arr, u) > out["envelope_at_first_singular"] + 0.1


def test_report_groups_a_tuning_sweep_by_its_grid_setting(tmp_path):
    """One law over a grid of C on five draws of a random request: one row per setting, and the two
    settings compared pair by pair on the same draws."""
    from orchestrator.report import grid_columns, paired_goal, score_stats
    rows = []
    for d in range(5):
        for c in (1.0, 2.0):
            rows.append({"law": 4, "draw": d, "steering.C": c, "outcome": "saturation",
                         "goal_met": int(c == 2.0 or d == 0), "t_reach_95": 3.0, "time_err_to_95": 0.1})
    _scored_csv(tmp_path, rows)
    runs = load_runs(tmp_path)
    assert grid_columns(runs) == ["steering.C"]
    stats = score_stats(runs)
    assert [(s.label, s.goal, s.scored) for s in stats] == [("4 scaled_null_motion (C = 1.0)", 1, 5),
                                                             ("4 scaled_null_motion (C = 2.0)", 5, 5)]
    (p,) = paired_goal(runs)
    assert (p.label_a, p.label_b, p.pairs, p.a_only, p.b_only) == (stats[0].label, stats[1].label, 5, 0, 4)
    write_report(tmp_path)
    assert (tmp_path / "goal.png").stat().st_size > 0 and (tmp_path / "error_time.png").stat().st_size > 0
    assert "| 4 scaled_null_motion (C = 2.0) | 1.000 (5/5; 0.566-1.000) |" in (tmp_path / "report.md").read_text()


SLEW = ROOT / "scenarios" / "closed_loop_singular_slew.toml"      # DSEA (law 8), closed loop


def test_a_reset_instance_runs_as_a_fresh_one_rows_checkpoints_and_dsea_memory(fmu_dir, tmp_path):
    """A sweep's worker runs on instances its last run kept, reset by fmi2Reset (run_one:
    run_scenario(reuse_instances=True)).  A DSEA slew on instances that ran another (other DSEA settings,
    another spacecraft) gives exactly what it gives on fresh instances: every row, result.csv, and at a
    checkpoint the FMUs' serialized states (DSEA's memory among the SteeringLaw's), the master's values
    and the rows kept beside it."""
    import json

    from orchestrator import fmi
    from orchestrator.run import Interrupted
    other = [("steering.dsea_d0", 2.0), ("steering.sda_sv_min", 0.1), ("spacecraft.k", 3.0)]

    def run(name, overrides, reuse, stop=None):
        return run_scenario(SLEW, overrides, tmp_path / name, fmu_dir=fmu_dir, figures=False,
                            compare_reference=False, stop_time=3.0, checkpoint_every=0.5, stop=stop,
                            reuse_instances=reuse)

    def checkpointed(name, reuse):
        calls = iter(range(10 ** 6))
        with pytest.raises(Interrupted):
            run(name, [], reuse, stop=lambda: "a test's stop" if next(calls) >= 230 else None)
        work = tmp_path / name / "unfinished"
        ck = json.loads((work / "checkpoint.json").read_text())
        ck.pop("wall_time_s")
        return ck, (work / "result.csv").read_bytes(), (work / "checkpoint_rows.f64").read_bytes()

    fmi.free_kept()
    run("dirty", other, True)
    used = {key: id(fmu) for key, fmu in fmi.kept().items()}
    assert {name for _, name, _ in used} == {"spacecraft", "steering", "cmg"}
    reused_ck = checkpointed("reused_ck", True)
    assert {key: id(fmu) for key, fmu in fmi.kept().items()} == used       # the same instances, kept again
    run("dirty_again", other, True)
    reused = run("reused", [], True)
    assert {key: id(fmu) for key, fmu in fmi.kept().items()} == used
    fmi.free_kept()
    fresh_ck = checkpointed("fresh_ck", False)
    fresh = run("fresh", [], False)
    assert fmi.kept() == {}
    assert reused_ck[0]["index"] == 230 and reused_ck == fresh_ck
    assert np.array_equal(reused.data, fresh.data, equal_nan=True) and len(fresh.data) == 301
    assert (reused.out_dir / "result.csv").read_bytes() == (fresh.out_dir / "result.csv").read_bytes()
    same = lambda s: {k: v for k, v in s.items() if k not in ("wall_time_s", "figures")}   # noqa: E731
    assert same(reused.summary) == same(fresh.summary)
    assert not np.array_equal(run("dirty_fresh", other, False).data, fresh.data)   # the dirtying run differs


def test_a_sweeps_scores_take_the_compiled_envelope_search_with_the_pythons_numbers(small, fmu_dir, monkeypatch):
    """A sweep's run scores the envelope's distance along its rays (envelope_reached, max_h_frac) with the
    search the CmgArray FMU ships compiled (orchestrator.results.envelope_distance): it is taken, and the
    rows are those of CMGSIM_KERNELS=python, where every kernel and that search run in Python."""
    from cmgphysics import envelope
    specs, files = sweep_runs(load_sweep(small, fmu_dir), fmu_dir)
    rows = {}
    for choice in ("compiled", "python"):
        if choice == "python":
            monkeypatch.setenv("CMGSIM_KERNELS", "python")
        else:
            monkeypatch.delenv("CMGSIM_KERNELS", raising=False)
        envelope._CACHE.clear()
        envelope._COMPILED.clear()
        rows[choice] = {s["run_id"]: {k: "" if v is None else str(v) for k, v in run_one(s, files).items()}
                        for s in specs}
        assert bool(envelope._COMPILED) == (choice == "compiled") and bool(envelope._CACHE) == (choice == "python")
    assert not any(r["outcome"].startswith("failed") for r in rows["python"].values()), rows["python"]
    same_rows(rows["compiled"], rows["python"], LINALG_RTOL)
