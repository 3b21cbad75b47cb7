"""What result.csv holds ([output] interval and variables, --output-interval, --variables) and what the
command line sets (--set of an unconnected input), issue 15."""
import json
import re
from pathlib import Path

import numpy as np
import pytest

from orchestrator.recorder import matches
from orchestrator.run import run_scenario

from support import SCEN, cmgsim

R2R = (SCEN / "rest_to_rest.toml").read_text()
OUTPUT = '\n[output]\ninterval = 0.1\nvariables = ["spacecraft.*", "cmg.gimbal_angle"]\n'
STOP = 5.05          # not a whole number of output intervals: the last row is the stop time's all the same


def lines(path):
    text = path.read_text().splitlines()
    return text[0].split(","), text[1:]


def without_run_details(summary):
    """summary.json but for what differs between two runs of the same thing (the wall time, the folder)."""
    return {k: v for k, v in summary.items() if k not in ("wall_time_s", "figures")}


@pytest.fixture(scope="module")
def full_and_thinned(fmu_dir, tmp_path_factory):
    """rest_to_rest to STOP s recording everything, and again with the [output] table OUTPUT."""
    folder = tmp_path_factory.mktemp("output")
    thinned_scen = folder / "rest_to_rest.toml"        # the same stem: the same figure name
    thinned_scen.write_text(R2R + OUTPUT)
    full = run_scenario(SCEN / "rest_to_rest.toml", [], folder / "full", fmu_dir=fmu_dir, stop_time=STOP)
    thinned = run_scenario(thinned_scen, [], folder / "thinned", fmu_dir=fmu_dir, stop_time=STOP)
    return full, thinned


def test_thinning_changes_neither_the_summary_nor_the_figure(full_and_thinned):
    full, thinned = full_and_thinned
    a = json.loads((full.out_dir / "summary.json").read_text())
    b = json.loads((thinned.out_dir / "summary.json").read_text())
    assert a["steps"] == b["steps"] == 505 and a["reference"]["available"]
    a.pop("scenario"), b.pop("scenario")                          # two files, the same but for [output]
    assert without_run_details(a) == without_run_details(b)
    # the figure draws cmg.h and steering.m, which result.csv left out: from the run's own rows
    (figure_a,), (figure_b,) = (map(Path, s["figures"]) for s in (a, b))
    assert figure_a.name == figure_b.name and figure_b.read_bytes() == figure_a.read_bytes()
    assert np.array_equal(full.data, thinned.data, equal_nan=True)   # the rows the summary read: every one


def test_thinned_rows_are_the_full_runs_rows_at_the_output_interval(full_and_thinned):
    full, thinned = full_and_thinned
    head_full, rows_full = lines(full.out_dir / "result.csv")
    head, rows = lines(thinned.out_dir / "result.csv")
    expected = ["time"] + [c for c in head_full if c.startswith("spacecraft.")] + \
        [f"cmg.gimbal_angle[{i}]" for i in range(1, 5)] + [c for c in head_full if c.startswith("applied:spacecraft.")]
    assert head == [c for c in head_full if c in expected] and sorted(head) == sorted(expected)
    assert len(rows_full) == 506 and len(rows) == 52                # 0, 0.1, ..., 5.0 and 5.05
    keep = [head_full.index(c) for c in head]
    picked = [",".join(rows_full[k].split(",")[j] for j in keep) for k in [*range(0, 506, 10), 505]]
    assert rows == picked                                           # the same text, bit for bit
    assert [float(r.split(",")[0]) for r in rows[-2:]] == [5.0, 5.05]


def test_result_csv_is_read_by_fmpy(full_and_thinned):
    from fmpy.util import read_csv
    for res in full_and_thinned:
        head, rows = lines(res.out_dir / "result.csv")
        traj = read_csv(res.out_dir / "result.csv")
        assert list(traj.dtype.names) == head
        assert np.array_equal(np.array([list(r) for r in traj]),
                              np.array([[float(x) for x in r.split(",")] for r in rows]), equal_nan=True)


@pytest.mark.parametrize("column,pattern,expect", [
    ("cmg.gimbal_angle[2]", "cmg.gimbal_angle", True),             # a vector by its base name
    ("cmg.gimbal_angle[2]", "cmg.gimbal_angle[2]", True),          # brackets are literal ...
    ("cmg.gimbal_angle[2]", "cmg.gimbal_angle[1]", False),         # ... not a character class
    ("cmg.gimbal_angle[2]", "cmg.gimbal_angle2", False),
    ("cmg.gimbal_angle[2]", "*.gimbal_*", True),
    ("cmg.gimbal_angle[2]", "cmg.gimbal_angl", False),
    ("applied:cmg.gimbal_rate_cmd[1]", "cmg.gimbal_rate_cmd", True),   # an applied input with its input
    ("applied:cmg.gimbal_rate_cmd[1]", "applied:*", True),
    ("cmg.gimbal_rate_cmd[1]", "applied:*", False),
    ("spacecraft.V", "spacecraft.?", True),
])
def test_variables_patterns(column, pattern, expect):
    assert matches(column, pattern) is expect


def test_the_command_line_overrides_the_output_table(fmu_dir, tmp_path):
    scen = tmp_path / "sim1.toml"
    scen.write_text((SCEN / "sim1_constant_torque.toml").read_text()
                    + '\n[output]\ninterval = 0.05\nvariables = ["steering.*"]\n')
    r = cmgsim("run", scen, "--stop", "0.2", "--fmus", fmu_dir, "--out", tmp_path / "a")
    assert r.returncode == 0, r.stderr
    head, rows = lines(tmp_path / "a" / "result.csv")
    assert all(c.split(".")[0] in ("time", "steering", "applied:steering") for c in head) and len(rows) == 5
    r = cmgsim("run", scen, "--stop", "0.2", "--fmus", fmu_dir, "--out", tmp_path / "b",
               "--output-interval", "0.1", "--variables", "cmg.h", "--variables", "cmg.torque[1],steering.m")
    assert r.returncode == 0, r.stderr
    head, rows = lines(tmp_path / "b" / "result.csv")
    assert head == ["time", "steering.m", "cmg.h[1]", "cmg.h[2]", "cmg.h[3]", "cmg.torque[1]"]
    assert [float(r.split(",")[0]) for r in rows] == [0.0, 0.1, 0.2]


def test_set_of_an_unconnected_input_is_a_constant_input(fmu_dir, tmp_path):
    """--set steering.torque_cmd=... does what the scenario's [inputs] does, vector and element alike."""
    sim1 = (SCEN / "sim1_constant_torque.toml").read_text()
    old = '"steering.torque_cmd" = [1.0, 0.0, 0.0]'
    assert old in sim1
    scen = tmp_path / "sim1.toml"
    scen.write_text(sim1.replace(old, '"steering.torque_cmd" = [0.0, 1.0, 0.5]'))
    common = ("--stop", "0.1", "--fmus", fmu_dir, "--variables", "steering.torque_cmd,cmg.gimbal_angle")
    r = cmgsim("run", scen, *common, "--out", tmp_path / "file")
    assert r.returncode == 0, r.stderr
    r = cmgsim("run", SCEN / "sim1_constant_torque.toml", *common, "--out", tmp_path / "set",
               "--set", "steering.torque_cmd=0,1,0", "--set", "steering.torque_cmd[3]=0.5")
    assert r.returncode == 0, r.stderr
    result = (tmp_path / "set" / "result.csv").read_text()
    assert result == (tmp_path / "file" / "result.csv").read_text()
    head, rows = lines(tmp_path / "set" / "result.csv")
    assert all(r.split(",")[1:4] == ["0.0", "1.0", "0.5"] for r in rows)
    gimbals = np.array([[float(x) for x in r.split(",")[4:]] for r in rows])
    assert np.ptp(gimbals[:, 0]) > 0                # the gimbals moved under the new request


@pytest.mark.slow
def test_the_sizes_the_command_line_page_gives_for_result_csv_are_those_of_the_runs(fmu_dir, tmp_path):
    """docs/command_line.md: rest_to_rest's result.csv, whole and thinned, in rows, columns and MB."""
    from support import ROOT
    text = " ".join((ROOT / "docs" / "command_line.md").read_text().split())
    stated = re.findall(r"(\d+) rows of (\d+) columns, ([0-9.]+) MB", text)
    assert len(stated) == 2, stated
    thinned = ["--output-interval", "0.1", "--variables", "spacecraft.*,cmg.gimbal_angle"]
    assert "`--output-interval 0.1 --variables 'spacecraft.*,cmg.gimbal_angle'` the same run writes" in text
    for (rows, cols, mb), extra in zip(stated, ([], thinned)):
        out = tmp_path / ("thinned" if extra else "whole")
        r = cmgsim("run", SCEN / "rest_to_rest.toml", *extra, "--fmus", fmu_dir, "--out", out, "--no-reference",
                   "--no-figure")
        assert r.returncode == 0, r.stderr
        header, body = lines(out / "result.csv")
        digits = len(mb.split(".")[1])
        assert (len(body), len(header), round((out / "result.csv").stat().st_size / 1e6, digits)) == \
            (int(rows), int(cols), float(mb))
