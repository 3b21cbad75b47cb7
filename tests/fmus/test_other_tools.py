"""The FMUs in tools the project did not write: fmpy's SSP reader and runner, Ecos (in-process and CLI),
the FMU Manipulation Toolbox's checker."""
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy.ssp.ssd import read_ssd, read_ssv

from orchestrator.master import CoSimulation
from orchestrator.results import column
from orchestrator.run import run_scenario
from orchestrator.scenario import ScenarioError, load_scenario
from orchestrator.ssp import PARAMETER_SET, export_ssp, simulate_with_fmpy

from support import ARRAYS, ROOT, SCEN

STOP = 5.0
SIGMA = [f"cmg.gimbal_angle[{i}]" for i in range(1, 5)]
Q = [f"spacecraft.q[{i}]" for i in range(1, 5)]


@pytest.fixture(scope="module")
def ssp(fmu_dir, tmp_path_factory):
    sim = CoSimulation(load_scenario(SCEN / "rest_to_rest.toml"), fmu_dir)
    return export_ssp(sim, tmp_path_factory.mktemp("ssp") / "rest_to_rest.ssp")


def ours(fmu_dir, tmp_path_factory, step):
    """cmgsim run --master jacobi: gimbal angles and attitude, one row per communication point."""
    res = run_scenario(SCEN / "rest_to_rest.toml", [], tmp_path_factory.mktemp("jacobi"), step=step,
                       master="jacobi", fmu_dir=fmu_dir, figures=False, compare_reference=False, stop_time=STOP)
    return res.data[:, 0], np.column_stack([column(res.columns, res.data, n) for n in SIGMA + Q])


def test_export_passes_fmpys_ssp_schema_and_carries_everything(ssp):
    ssd = read_ssd(str(ssp))                      # validates SystemStructureDescription.xsd
    comps = {c.name: c for c in ssd.system.elements}
    assert set(comps) == {"spacecraft", "steering", "cmg"}
    assert len(ssd.system.connections) == 3 + 4 + 4 + 3 + 3
    kinds = {(c.name, k.name): k.kind for c in comps.values() for k in c.connectors}
    assert kinds[("cmg", "gimbal_rate_cmd[1]")] == "input" and kinds[("cmg", "torque[3]")] == "output"
    with zipfile.ZipFile(ssp) as z:
        names = set(z.namelist())
    assert {"resources/CmgArray.fmu", "resources/SteeringLaw.fmu", "resources/Spacecraft.fmu"} <= names
    values = {}
    for c in comps.values():
        (binding,) = c.parameterBindings
        pset = read_ssv(str(ssp), resource=binding.source)          # validates the .ssv schema
        assert pset.name == PARAMETER_SET
        values.update({f"{c.name}.{p.name}": p.value for p in pset.parameters})
    assert values["spacecraft.q0[2]"] == "0.7071" and values["steering.law"] == "4"
    assert values["cmg.h_wheel[3]"] == "1.15" and values["spacecraft.I[1,1]"] == "15.0"


def test_another_array_exports_and_runs_in_fmpys_ssp_runner(fmu_dir, tmp_path):
    """The roof's scenario as an SSP package: its own FMUs (CmgArray_roof6, SteeringLaw_roof6) and six
    gimbals' parameters, which fmpy's runner applies: the slew starts and all six gimbals move."""
    sim = CoSimulation(load_scenario(SCEN / f"{ARRAYS[0]}_slew.toml"), fmu_dir)
    ssp = export_ssp(sim, tmp_path / "roof.ssp")
    ssd = read_ssd(str(ssp))
    with zipfile.ZipFile(ssp) as z:
        assert {f"resources/CmgArray_{ARRAYS[0]}.fmu", f"resources/SteeringLaw_{ARRAYS[0]}.fmu"} <= set(z.namelist())
    (binding,) = next(c for c in ssd.system.elements if c.name == "cmg").parameterBindings
    values = {p.name: p.value for p in read_ssv(str(ssp), resource=binding.source).parameters}
    assert values["h_wheel[6]"] == "0.7667"
    r = simulate_with_fmpy(ssp, stop_time=1.0, step_size=0.01)
    assert r["spacecraft.att_error"][0] == pytest.approx(np.pi / 2, abs=0.01)
    assert r["spacecraft.att_error"][-1] < r["spacecraft.att_error"][0] - 0.01
    for i in range(1, 7):
        assert np.ptp(r[f"cmg.gimbal_angle[{i}]"]) > 1e-3, i


def test_a_tabulated_input_cannot_be_exported(fmu_dir, tmp_path):
    sim = CoSimulation(load_scenario(SCEN / "sim2_switching_torque.toml"), fmu_dir)
    with pytest.raises(ScenarioError, match=r"input steering.torque_cmd\[1\] is tabulated"):
        export_ssp(sim, tmp_path / "x.ssp")


def fmpy_runner(ssp, step, stop_time=STOP):
    r = simulate_with_fmpy(ssp, stop_time, step)
    return r["time"], np.column_stack([r[n] for n in SIGMA + Q])


def test_fmpys_ssp_runner_through_simulate_with_fmpy_applies_the_scenario(ssp):
    """The package's parameters reach the FMUs (the slew starts from q0 = (0.7071, 0.7071, 0, 0) and
    closes in on the target) and the Boolean failed[i] = "false" keeps every gimbal working."""
    r = simulate_with_fmpy(ssp, stop_time=2.0, step_size=0.01)
    att = r["spacecraft.att_error"]
    assert att[0] == pytest.approx(np.pi / 2, abs=0.01) and att[-1] < 1.5          # measured 1.44 at 2 s
    for i in range(1, 5):
        assert np.ptp(r[f"cmg.gimbal_angle[{i}]"]) > 0.01, i         # every gimbal moved


@pytest.mark.slow
def test_fmpy_ssp_runner_agrees_with_cmgsim_jacobi(ssp, fmu_dir, tmp_path_factory):
    """fmpy's runner is a Jacobi master, with two differences from ours, read off its source:

    * it records the values after the step from t to t + h under time t: we compare its row k
      with our row k + 1;
    * it starts every connector at 0.0 instead of the consistent initial values, so the CMG
      gets a zero rate command for the first two steps (the second because the steering law's
      output it then receives was computed from the zeroed inputs).  Its gimbal angles lag ours
      by two steps of the initial gimbal motion, 2 h |sigma_dot_i(0)|, a difference that halves
      with the step -- which is what we assert, rather than a looser tolerance.
    """
    diffs = []
    for h in (0.01, 0.005):
        t_f, x_f = fmpy_runner(ssp, h)
        t_o, x_o = ours(fmu_dir, tmp_path_factory, h)
        n = len(t_o) - 1                          # its loop may take one extra step past stop_time
        assert np.allclose(t_f[:n] + h, t_o[1:], atol=1e-9)
        d = np.abs(x_f[:n] - x_o[1:])
        rate0 = np.abs(x_o[1, :4] - x_o[0, :4]) / h        # |sigma_dot(0)| of our run
        assert np.max(d[:, :4]) <= 2 * h * rate0.max() * 1.05
        diffs.append((np.max(d[:, :4]), np.max(d[:, 4:])))
    (s1, q1), (s2, q2) = diffs
    assert 1.9 < s1 / s2 < 2.1 and 1.8 < q1 / q2 < 2.2, diffs


def ecos_rows(sim, names, steps):
    rows = [[sim.get_time()] + [sim.get_real(n.replace(".", "::", 1)) for n in names]]
    for _ in range(steps):
        sim.step(1)
        rows.append([sim.get_time()] + [sim.get_real(n.replace(".", "::", 1)) for n in names])
    return np.array(rows)


def test_an_ecos_csv_header_with_commas_in_its_names_is_read(tmp_path):
    """Ecos names a matrix element I[1,2] without quotes: a plain CSV reader sees two columns."""
    from orchestrator.hostenv import read_ecos_csv
    path = tmp_path / "r.csv"
    path.write_text("time,spacecraft::I[1,1][REAL],spacecraft::I[1,2][REAL],steering::law[INTEGER],"
                    "cmg::gimbal_angle[1][REAL]\n0.000000,15.000000,0.500000,4,0.000000\n"
                    "0.010000,15.000000,0.500000,4,0.012500\n")
    cols = read_ecos_csv(path)
    assert list(cols) == ["time", "spacecraft.I[1,1]", "spacecraft.I[1,2]", "steering.law", "cmg.gimbal_angle[1]"]
    assert cols["spacecraft.I[1,2]"].tolist() == [0.5, 0.5] and cols["cmg.gimbal_angle[1]"][1] == 0.0125
    path.write_text("time,spacecraft::I[1,2][REAL\n0.0,1.0\n")
    with pytest.raises(ValueError, match="unbalanced brackets"):
        read_ecos_csv(path)


#: the same algorithm on the same FMUs: only the order of floating-point operations may differ
SAME_ALGORITHM = 1e-10


@pytest.mark.slow
def test_ecos_in_process_agrees_with_cmgsim_jacobi(ssp, fmu_dir, tmp_path_factory):
    from orchestrator.hostenv import import_ecospy
    ecospy = import_ecospy()
    EcosLib, EcosSimulation = ecospy.EcosLib, ecospy.EcosSimulation
    EcosLib.set_log_level("warn")
    h = 0.01
    sim = EcosSimulation(step_size=h, ssp_path=str(ssp))
    assert sim.init(parameter_set=PARAMETER_SET)
    assert sim.get_real("spacecraft::q0[2]") == 0.7071 and sim.get_integer("steering::law") == 4
    e = ecos_rows(sim, SIGMA + Q, int(round(STOP / h)))
    sim.terminate()
    t_o, x_o = ours(fmu_dir, tmp_path_factory, h)
    assert np.allclose(e[:, 0], t_o, atol=1e-9)
    assert np.max(np.abs(e[:, 1:] - x_o)) < SAME_ALGORITHM
    assert np.ptp(x_o[:, 0]) > 0.5                       # the gimbals really moved


@pytest.mark.slow
def test_ecos_command_line_runs_the_fmus_with_the_printed_environment(ssp, fmu_dir, tmp_path, tmp_path_factory):
    """`ecos simulate` is not a Python host: it runs the FMUs only with `cmgsim env`'s LD_PRELOAD."""
    from orchestrator.hostenv import ecos_executable, read_ecos_csv
    exports = subprocess.run(["cmgsim", "env"], capture_output=True, text=True, check=True,
                             env=dict(os.environ, PATH=os.path.dirname(__import__("sys").executable) + os.pathsep
                                      + os.environ.get("PATH", ""))).stdout
    env = dict(os.environ)
    for line in exports.strip().splitlines():
        key, value = line.removeprefix("export ").split("=", 1)
        env[key] = value.strip("'")
    h = 0.01
    cmd = [str(ecos_executable()), "simulate", "--path", str(ssp), "--stepSize", str(h), "--stopTime", str(STOP),
           "--parameterSet", PARAMETER_SET, "--noParallel"]
    r = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    csv = tmp_path / f"{ssp.stem}.csv"
    cols = read_ecos_csv(csv)
    assert cols["spacecraft.I[1,1]"][0] > 0 and "spacecraft.I[1,2]" in cols    # names with commas read whole
    x_e = np.column_stack([cols[n] for n in SIGMA + Q])
    t_o, x_o = ours(fmu_dir, tmp_path_factory, h)
    assert np.allclose(cols["time"], t_o, atol=1e-9)
    # Ecos writes six decimals ("%f"): each value is ours rounded, within half a unit of the 6th decimal
    assert np.max(np.abs(x_e - x_o)) <= 0.5e-6 * (1 + 1e-6) + SAME_ALGORITHM
    # and without the preload the same program cannot run them: the FMUs' front cannot load pythonfmu's
    # binary (it needs libpython's symbols), so each fmi2Instantiate fails with the reason at fmi2Fatal;
    # ecos goes on without the instances (its CSV all zeros)
    bare = {k: v for k, v in env.items() if k != "LD_PRELOAD"}
    r = subprocess.run(cmd + ["--logLevel", "debug"], cwd=tmp_path, env=bare, capture_output=True, text=True,
                       timeout=600)
    out = r.stdout + r.stderr
    assert out.count("fmi2Fatal cannot load pythonfmu's binary") == 3 and "undefined symbol" in out, out[-3000:]
    assert not np.column_stack(list(read_ecos_csv(csv).values()))[:, 2:].any()


def test_the_fmus_page_variable_tables_are_the_generated_ones(fmu_paths):
    from orchestrator.describe import END, FMUS_PAGE, START, tables_markdown
    text = (ROOT / FMUS_PAGE).read_text()
    block = text[text.index(START) + len(START):text.index(END)].strip("\n")
    assert block == tables_markdown(fmu_paths).strip("\n"), f"run `cmgsim describe --readme {FMUS_PAGE}`"


def test_the_fmus_page_says_what_a_host_gets_as_the_state_machine_has_it():
    from fmus.lifecycle import host_guide_markdown
    from orchestrator.describe import FMUS_PAGE, HOST_END, HOST_START, generated_block
    block = generated_block((ROOT / FMUS_PAGE).read_text(), HOST_START, HOST_END)
    assert block == host_guide_markdown(), f"run `cmgsim describe --readme {FMUS_PAGE}`"


def test_the_front_s_state_table_is_generated_from_the_registry():
    """fmus/native/fmi2_lifecycle.h is fmus/lifecycle.py's table, as `python -m fmus.lifecycle` writes it."""
    from fmus import lifecycle
    assert lifecycle.HEADER.read_text(encoding="utf-8") == lifecycle.c_header(), "run `python -m fmus.lifecycle`"


def test_ecospy_loads_with_the_tbb_from_pypi_alone(tmp_path):
    """ecospy's native library finds libtbb.so.12 from PyPI's tbb wheel, with no system package and no
    LD_LIBRARY_PATH set by hand; `cmgsim env` gives the `ecos` program that folder."""
    import sys
    from orchestrator.hostenv import TBB_SONAME, environment_libdir, host_environment
    assert (environment_libdir() / TBB_SONAME).is_file()
    env = {k: v for k, v in os.environ.items() if k not in ("LD_LIBRARY_PATH", "LD_PRELOAD")}
    code = "from orchestrator.hostenv import import_ecospy; print(import_ecospy().EcosSimulation.__name__)"
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0 and r.stdout.strip() == "EcosSimulation", r.stderr[-2000:]
    assert host_environment()["LD_LIBRARY_PATH"].split(os.pathsep)[0] == str(environment_libdir())


@pytest.mark.parametrize("model", ["CmgArray", "SteeringLaw", "Spacecraft"])
def test_fmu_manipulation_toolbox_finds_them_compliant(fmu_paths, model):
    """A second checker besides fmpy's: `fmutool -check` validates modelDescription.xml against the FMI
    2.0 schema (min and max included) and the rules the schema cannot express (causality, variability,
    initial, start values, ModelStructure), and exits with status 7 on any error it finds."""
    fmutool = Path(sys.executable).with_name("fmutool")          # the venv's, installed by the test extras
    r = subprocess.run([str(fmutool), "-input", str(fmu_paths[model]), "-check"], capture_output=True, text=True,
                       timeout=300)
    out = r.stdout + r.stderr
    assert r.returncode == 0 and "ERROR" not in out and "WARNING" not in out, out
    assert "This FMU seems to be compliant with FMI-2.0." in out and "No semantic error against the FMI-2" in out, out
