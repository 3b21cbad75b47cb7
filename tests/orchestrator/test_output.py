"""What result.csv holds ([output] interval and variables, --output-interval, --variables) and what the
command line sets (--set of an unconnected input), issue 15."""
import json
import math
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


def _powers_and_neighbours():
    """Every power of two, a double's neighbours of each, and decimals next to the midpoints where a
    rounding to 15, 16 or 17 digits is closest to a tie (numbers a quick path could get wrong)."""
    import random
    powers = [math.ldexp(1.0, k) for k in range(-1074, 1024)]
    out = powers + [float(np.nextafter(p, 0.0)) for p in powers] + [float(np.nextafter(p, np.inf)) for p in powers[:-1]]
    rng = random.Random(28)
    for _ in range(20000):
        k, digits = rng.randint(-300, 300), str(rng.randint(10 ** 15, 10 ** 16 - 1))
        out += [float(f"{digits[0]}.{digits[1:]}5e{k}"), float(f"{digits[0]}.{digits[1:-1]}5e{k}")]
        short = float(f"{digits[0]}.{digits[1:8]}e{k}")
        out += [short, float(np.nextafter(short, np.inf)), float(np.nextafter(short, -np.inf))]
    return out


def test_compiled_text_of_numbers_is_repr(fmu_paths, monkeypatch):
    """result.csv's numbers as the kernels a built FMU ships write them (kernels.c's cmgsim_format_rows,
    what a run on cmgsim's FMUs writes) are Python's repr of each: the shortest decimal that reads back
    as the same double.  Over special values, every power of two and its neighbours, numbers next to
    rounding ties, and random bit patterns of every exponent, signs both ways."""
    from orchestrator.fmi import shipped_kernels
    from orchestrator.recorder import RowText
    monkeypatch.delenv("CMGSIM_KERNELS", raising=False)
    lib = shipped_kernels(fmu_paths["CmgArray"])
    assert lib is not None and hasattr(lib, "cmgsim_format_rows")
    bits = np.random.default_rng(28).integers(0, 2 ** 64, size=200_000, dtype=np.uint64)
    values = [0.0, -0.0, np.inf, -np.inf, np.nan, -np.nan, 0.1, 1 / 3, 1e15, 1e16, 1e-4, 1e-5, 5e-324,
              2.2250738585072014e-308, 1.7976931348623157e308, 9007199254740993.0]
    values += _powers_and_neighbours() + bits.view(np.float64).tolist()
    values += [-x for x in values]
    width = 3             # three columns a row, the middle one left out of the file, as a column not chosen
    padded = values + [0.0] * (-len(values) % 2)
    rows = [(padded[i], 12345.678, padded[i + 1]) for i in range(0, len(padded), 2)]
    text = RowText([0, 2], width, [0, 1, 2], lib)
    assert text.compiled
    for start in range(0, len(rows), 5000):       # in batches, as a run passes them, with the same cache
        batch = rows[start:start + 5000]
        lines = text.lines(batch).decode().splitlines()
        assert lines == [f"{a!r},{b!r}" for a, _, b in batch]
        for line, (a, _, b) in zip(lines, batch):
            for s, x in zip(line.split(","), (a, b)):
                back = float(s)        # an exact round trip: the same double, its sign, NaN as NaN
                if math.isnan(x):
                    assert math.isnan(back)
                else:
                    assert back == x and math.copysign(1, back) == math.copysign(1, x)


def test_runs_on_cmgsims_fmus_write_the_compiled_text(fmu_dir, monkeypatch):
    """A run's recorder formats with the kernels its FMUs ship (so the tests of result.csv's text above
    check the compiled form), and with repr when CMGSIM_KERNELS=python chooses the Python forms
    (tests/fmus/test_kernels.py compares the two runs' result.csv byte for byte)."""
    from orchestrator.master import CoSimulation
    from orchestrator.recorder import Recorder
    from orchestrator.scenario import load_scenario
    monkeypatch.delenv("CMGSIM_KERNELS", raising=False)
    assert Recorder(CoSimulation(load_scenario(SCEN / "rest_to_rest.toml"), fmu_dir)).text.compiled
    monkeypatch.setenv("CMGSIM_KERNELS", "python")
    assert not Recorder(CoSimulation(load_scenario(SCEN / "rest_to_rest.toml"), fmu_dir)).text.compiled
