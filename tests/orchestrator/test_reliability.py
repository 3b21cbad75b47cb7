"""Hardware faults, rate limits, checkpoints and bad input (issue: reliability)."""
from pathlib import Path

import numpy as np
import pytest

from orchestrator.results import column
from orchestrator.run import run_scenario
from support import ROOT, SCEN, cmgsim


def failure_at(gimbal, t):
    sig = {"time": [0.0, t], "values": [[False] * 4, [i == gimbal - 1 for i in range(4)]]}
    return {"cmg.failed": sig, "steering.failed": sig}


@pytest.mark.slow
def test_a_failed_gimbal_holds_its_angle_and_the_others_finish_the_slew(fmu_dir, tmp_path):
    res = run_scenario(SCEN / "cmg_failure.toml", [], tmp_path, fmu_dir=fmu_dir, figures=False)
    s = res.summary
    assert s["failures"] == [{"gimbal": 2, "time": 5.0}]
    assert s["completed"] and s["final_att_error"] < 1e-3 and s["first_singular_time"] is None
    assert s["reference"] == {"available": False, "why": "gimbal failures are not part of the monolithic reference"}
    t = res.data[:, 0]
    sigma2 = column(res.columns, res.data, "cmg.gimbal_angle[2]")
    rate2 = column(res.columns, res.data, "cmg.gimbal_rate[2]")
    cmd2 = column(res.columns, res.data, "steering.gimbal_rate_cmd[2]")
    after = t >= 5.0
    assert np.all(sigma2[after] == sigma2[np.argmax(after)]) and np.all(rate2[after] == 0.0)
    assert np.all(cmd2[after] == 0.0)                       # the steering law stopped using it
    assert np.ptp(sigma2[~after]) > 0.1                     # it did move before


def test_the_failure_scenario_says_which_gimbal_fails_and_when():
    """Its description names the gimbal and the time at which the failed[i] inputs turn true."""
    import re
    from orchestrator.scenario import input_signal, load_scenario
    scen = load_scenario(SCEN / "cmg_failure.toml")
    gimbal, t = re.search(r"gimbal (\d+) failing at t = ([0-9.]+) s", scen.description).groups()
    for key in ("cmg.failed", "steering.failed"):
        signals = input_signal(scen, key, scen.inputs[key], 4)
        fails = {i + 1: float(sig.time[np.argmax(sig.values != 0)]) for i, sig in enumerate(signals)
                 if np.any(sig.values != 0)}
        assert fails == {int(gimbal): float(t)}, key


@pytest.mark.slow
def test_a_failure_the_remaining_gimbals_cannot_absorb_is_reported(fmu_dir, tmp_path):
    res = run_scenario(SCEN / "cmg_failure.toml", [], tmp_path, fmu_dir=fmu_dir, figures=False,
                       compare_reference=False, inputs=failure_at(1, 5.0))
    s = res.summary
    assert s["failures"] == [{"gimbal": 1, "time": 5.0}]
    assert not s["completed"] and s["final_att_error"] > 0.1          # measured 0.150 rad
    assert 10.0 < s["first_singular_time"] < 12.0                      # measured 10.93 s
    assert "met a singular configuration" in s["why_not_completed"]


def test_per_gimbal_rate_saturation_shows_in_the_delivered_torque(fmu_dir, tmp_path):
    res = run_scenario(SCEN / "sim1_constant_torque.toml", [("cmg.gimbal_rate_max", 0.5)], tmp_path,
                       fmu_dir=fmu_dir, figures=False, compare_reference=False, stop_time=1.0)
    delivered = column(res.columns, res.data, "cmg.torque")
    requested = column(res.columns, res.data, "steering.torque_cmd")
    promised = column(res.columns, res.data, "steering.torque_out")
    rates = column(res.columns, res.data, "cmg.gimbal_rate")
    commanded = column(res.columns, res.data, "steering.gimbal_rate_cmd")
    assert np.max(np.abs(rates)) <= 0.5
    assert np.max(np.abs(commanded)) > 1.0                  # the law asks for more than the hardware gives
    assert np.allclose(promised, requested, atol=1e-9)      # the law believes it delivers the request
    assert np.max(np.linalg.norm(delivered - requested, axis=1)) > 0.3
    unlimited = run_scenario(SCEN / "sim1_constant_torque.toml", [], tmp_path / "ref", fmu_dir=fmu_dir,
                             figures=False, compare_reference=False, stop_time=1.0)
    d = column(unlimited.columns, unlimited.data, "cmg.torque")[1:]
    assert np.allclose(d, requested[1:], atol=1e-9)         # without the limit it is delivered


# ------------------------------------------------------------------ checkpoints

import json
import os
import signal
import subprocess
import sys
import time as _time


def start(*args):
    return subprocess.Popen([sys.executable, "-m", "orchestrator.cli", *map(str, args)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for(path, proc, timeout=300):
    t0 = _time.time()
    while not path.exists():
        assert proc.poll() is None, proc.communicate()
        assert _time.time() - t0 < timeout
        _time.sleep(0.05)


def parses(csv):
    lines = csv.read_text().splitlines()
    header = lines[0].split(",")
    rows = np.array([[float(x) for x in line.split(",")] for line in lines[1:]])
    assert rows.shape[1] == len(header)
    return rows


RUN = ("run", SCEN / "rest_to_rest.toml", "--stop", "20")
#: what result.csv holds: everything at every step, or a few variables every 0.1 s (not a divisor of the
#: checkpoint period 0.75 s: a checkpoint falls between two rows of result.csv)
OUTPUT = {"every step": (), "thinned": ("--output-interval", "0.1", "--variables", "spacecraft.*,cmg.gimbal_angle")}


def summary_of(folder):
    """summary.json but for what differs between two runs of the same thing (the wall time, the folder)."""
    s = json.loads((folder / "summary.json").read_text())
    return {k: v for k, v in s.items() if k not in ("wall_time_s", "figures")}


@pytest.fixture(scope="module")
def uninterrupted(fmu_dir, tmp_path_factory):
    """The folder of the uninterrupted run, by output choice (each run once, when first asked for)."""
    folders = {}

    def folder(output):
        if output not in folders:
            out = tmp_path_factory.mktemp("whole")
            r = cmgsim(*RUN, *OUTPUT[output], "--fmus", fmu_dir, "--out", out)
            assert r.returncode == 0, r.stderr
            folders[output] = out
        return folders[output]
    return folder


@pytest.mark.slow
@pytest.mark.parametrize("output", OUTPUT)
def test_sigterm_leaves_a_checkpoint_and_resume_is_bit_identical(fmu_dir, tmp_path, uninterrupted, output):
    proc = start(*RUN, *OUTPUT[output], "--fmus", fmu_dir, "--out", tmp_path, "--checkpoint-every", "0.75")
    wait_for(tmp_path / "unfinished" / "checkpoint.json", proc)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130 and "interrupted by signal 15" in err and f"cmgsim resume {tmp_path}" in err
    rows = parses(tmp_path / "unfinished" / "result.csv")
    assert 0 < rows[-1, 0] < 20.0                          # stopped part-way
    assert not (tmp_path / "result.csv").exists()          # nothing finished: nothing in the folder itself
    before = (tmp_path / "unfinished" / "result.csv").read_bytes()
    r = cmgsim("resume", tmp_path)
    assert r.returncode == 0, r.stderr
    after = (tmp_path / "result.csv").read_bytes()
    assert after.startswith(before)                         # appended, not rewritten
    assert after == (uninterrupted(output) / "result.csv").read_bytes()    # and bit for bit the uninterrupted run
    # the summary read every step, also of the steps before the checkpoint, whatever result.csv holds
    assert summary_of(tmp_path) == summary_of(uninterrupted("every step"))


@pytest.mark.slow
@pytest.mark.parametrize("output", OUTPUT)
def test_a_killed_run_leaves_a_parseable_result_and_resumes_from_its_last_checkpoint(fmu_dir, tmp_path,
                                                                                      uninterrupted, output):
    proc = start(*RUN, *OUTPUT[output], "--fmus", fmu_dir, "--out", tmp_path, "--checkpoint-every", "0.75")
    wait_for(tmp_path / "unfinished" / "checkpoint.json", proc)
    _time.sleep(1.0)
    proc.kill()                                             # SIGKILL: no handler runs
    proc.communicate()
    rows = parses(tmp_path / "unfinished" / "result.csv")
    assert len(rows) >= 2
    r = cmgsim("resume", tmp_path)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "result.csv").read_bytes() == (uninterrupted(output) / "result.csv").read_bytes()
    assert summary_of(tmp_path) == summary_of(uninterrupted("every step"))


def stop_after(steps):
    """A stop callback that stops a run before its step ``steps + 1``."""
    calls = iter(range(10**9))
    return lambda: "a test's stop" if next(calls) >= steps else None


def files(folder):
    return {p.name: p.read_bytes() if p.is_file() else None for p in folder.iterdir()}


def test_a_checkpoint_without_its_rows_is_a_clear_error(fmu_dir, tmp_path):
    from orchestrator.run import Interrupted
    with pytest.raises(Interrupted, match="continue with `cmgsim resume"):
        run_scenario(SCEN / "sim1_constant_torque.toml", [], tmp_path, fmu_dir=fmu_dir, stop_time=0.5,
                     checkpoint_every=0.1, output_interval=0.05, stop=stop_after(40))
    (tmp_path / "unfinished" / "checkpoint_rows.f64").unlink()
    r = cmgsim("resume", tmp_path)
    assert r.returncode == 2 and "checkpoint_rows.f64 (every row of the run) is missing" in r.stderr, r.stderr


def test_a_finished_run_drops_its_checkpoint_and_resume_says_there_is_nothing_to_resume(fmu_dir, tmp_path):
    r = cmgsim("run", SCEN / "sim1_constant_torque.toml", "--stop", "0.5", "--checkpoint-every", "0.1",
               "--fmus", fmu_dir, "--out", tmp_path)
    assert r.returncode == 0, r.stderr
    assert set(files(tmp_path)) == {"result.csv", "summary.json", "sim1_constant_torque_scaled_null_motion.png"}
    r = cmgsim("resume", tmp_path)
    assert r.returncode == 2 and f"{tmp_path} holds a finished run and has no stopped run to resume" in r.stderr


def test_a_stopped_run_leaves_the_last_finished_run_as_it_was(fmu_dir, tmp_path):
    from orchestrator.run import Interrupted
    args = (SCEN / "sim1_constant_torque.toml", [], tmp_path)
    run_scenario(*args, fmu_dir=fmu_dir, stop_time=0.5, compare_reference=False)
    before = files(tmp_path)
    with pytest.raises(Interrupted) as info:
        run_scenario(*args, fmu_dir=fmu_dir, stop_time=0.5, stop=stop_after(30))
    assert str(info.value) == (f"interrupted by a test's stop at t = 0.15 s; the steps so far are in "
                               f"{tmp_path}/unfinished/ ({tmp_path} still holds the last finished run); a run "
                               f"started with --checkpoint-every T can be resumed from where it stopped")
    assert info.value.folder == tmp_path / "unfinished"
    assert len(parses(tmp_path / "unfinished" / "result.csv")) == 31
    assert {k: v for k, v in files(tmp_path).items() if k != "unfinished"} == before


def test_a_run_refused_at_set_up_touches_nothing_in_its_folder(fmu_dir, tmp_path):
    args = ("run", SCEN / "sim1_constant_torque.toml", "--stop", "0.5", "--fmus", fmu_dir, "--out", tmp_path)
    assert cmgsim(*args).returncode == 0
    before = files(tmp_path)
    assert {"result.csv", "summary.json", "sim1_constant_torque_scaled_null_motion.png"} <= set(before)
    r = cmgsim(*args, "--set", "steering.law=99")
    assert r.returncode == 2 and "rejected its set-up" in r.stderr, r.stderr
    assert files(tmp_path) == before


def test_a_new_run_replaces_every_file_of_the_last_one(fmu_dir, tmp_path):
    """Never one run's result beside another's summary or figure; files that are not a run's stay."""
    (tmp_path / "notes.txt").write_text("mine")
    run_scenario(SCEN / "sim1_constant_torque.toml", [], tmp_path, fmu_dir=fmu_dir, stop_time=0.5,
                 compare_reference=False)
    assert (tmp_path / "sim1_constant_torque_scaled_null_motion.png").is_file()
    res = run_scenario(SCEN / "rest_to_rest.toml", [], tmp_path, fmu_dir=fmu_dir, stop_time=0.5, figures=False,
                       compare_reference=False)
    assert set(files(tmp_path)) == {"result.csv", "summary.json", "notes.txt"}
    assert json.loads((tmp_path / "summary.json").read_text())["scenario"] == str(SCEN / "rest_to_rest.toml")
    assert len(parses(tmp_path / "result.csv")) == len(res.data) == 51


def test_runs_with_other_settings_sit_side_by_side_in_folders_named_as_their_figures(fmu_dir, tmp_path,
                                                                                     monkeypatch):
    monkeypatch.chdir(tmp_path)
    for overrides in ([], [("steering.law", 0)], [("steering.law", 0), ("cmg.gimbal_rate_max", 0.5)]):
        run_scenario(SCEN / "sim1_constant_torque.toml", overrides, fmu_dir=fmu_dir, stop_time=0.5,
                     compare_reference=False)
    names = {"sim1_constant_torque_scaled_null_motion", "sim1_constant_torque_pseudoinverse",
             "sim1_constant_torque_pseudoinverse_cmg.gimbal_rate_max=0.5"}
    assert {p.name for p in (tmp_path / "out").iterdir()} == names
    for name in names:
        assert set(files(tmp_path / "out" / name)) == {"result.csv", "summary.json", f"{name}.png"}


def test_the_console_says_when_a_run_replaces_an_earlier_one(fmu_dir, tmp_path, capsys):
    from orchestrator import cli
    args = ["run", str(SCEN / "sim1_constant_torque.toml"), "--stop", "0.5", "--fmus", str(fmu_dir),
            "--out", str(tmp_path), "--format", "svg"]
    said = []
    for _ in range(2):
        assert cli.main(args) == 0
        said.append(capsys.readouterr().out.splitlines()[-1])
    assert said[0] == (f"  wrote {tmp_path}/result.csv, summary.json, "
                       f"{tmp_path}/sim1_constant_torque_scaled_null_motion.svg")
    assert said[1] == said[0] + f"; they replace the earlier run's in {tmp_path}"


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_the_reference_leaves_the_whole_run_and_its_summary(fmu_dir, tmp_path, monkeypatch,
                                                                            capsys, signum):
    from orchestrator import cli, run

    def signalled(sim, cols, data):       # the signal arrives while the monolithic reference is computed
        os.kill(os.getpid(), signum)
        _time.sleep(5)
        raise AssertionError("the signal did not stop the reference")
    monkeypatch.setattr(run, "_reference_summary", signalled)
    before = signal.signal(signum, signal.SIG_IGN)     # whatever the process had: the run handles it
    try:
        status = cli.main(["run", str(SCEN / "rest_to_rest.toml"), "--stop", "0.5", "--fmus", str(fmu_dir),
                           "--out", str(tmp_path)])
    finally:
        assert signal.signal(signum, before) == signal.SIG_IGN        # and puts it back
    err = capsys.readouterr().err
    assert status == 130 and err == (f"cmgsim: interrupted after the run: {tmp_path}/result.csv and summary.json "
                                   f"hold all of it, without the comparison with the monolithic reference and "
                                   f"the figure\n")
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["steps"] == len(parses(tmp_path / "result.csv")) - 1 == 50
    assert s["reference"] == {"available": False, "why": "interrupted before it was computed"}
    assert set(files(tmp_path)) == {"result.csv", "summary.json"}


def test_resume_without_a_checkpoint_is_a_clear_error(tmp_path):
    r = cmgsim("resume", tmp_path)
    assert r.returncode == 2 and "has no stopped run to resume (no unfinished/checkpoint.json" in r.stderr
    assert "Traceback" not in r.stderr


# ------------------------------------------------------------------ bad input, everywhere a user gives it

SIM1 = (SCEN / "sim1_constant_torque.toml").read_text()
R2R = (SCEN / "rest_to_rest.toml").read_text()


def edited(text, old, new):
    assert old in text
    return text.replace(old, new)


def bad_fmu(kind, fmu_paths, tmp_path):
    import zipfile
    src = fmu_paths["CmgArray"]
    dst = tmp_path / "CmgArray.fmu"
    if kind == "truncated":
        dst.write_bytes(src.read_bytes()[: src.stat().st_size // 2])
    elif kind == "not a zip":
        dst.write_text("this is not an FMU\n")
    else:   # a modelDescription.xml whose GUID is not the one the FMU was built with
        with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
            for item in zin.infolist():
                data = zin.read(item.filename)
                if item.filename == "modelDescription.xml":
                    import re
                    data = re.sub(rb'guid="[^"]+"', b'guid="00000000-0000-0000-0000-000000000000"', data)
                zout.writestr(item, data)
    return dst


CMG_REFUSED = "FMU cmg (CmgArray) rejected its set-up: cmg (CmgArray), evaluating outputs at t = 0: h_wheel[1] = -1.0"

CASES = [
    ("unknown instance", SIM1, ('"cmg.gimbal_angle -> steering.gimbal_angle"', '"cmgx.gimbal_angle -> steering.gimbal_angle"'),
     (), ["unknown instance 'cmgx'"]),
    ("unknown law", SIM1, None, ("--set", "steering.law=99"), ["rejected its set-up", "unknown steering law 99"]),
    ("text for a number", SIM1, ('"steering.C" = 1.25', '"steering.C" = "big"'), (), ["steering.C", "needs a number, got 'big'"]),
    ("fraction for an Integer", SIM1, ('"steering.law" = 4 ', '"steering.law" = 4.5 '), (), ["law is an Integer, got 4.5"]),
    ("NaN parameter", SIM1, ('"steering.C" = 1.25', '"steering.C" = nan'), (), ["C = nan must be finite"]),
    ("infinite parameter", SIM1, ('"steering.p" = 1.5', '"steering.p" = inf'), (), ["p = inf must be finite"]),
    ("zero step", SIM1, ("step = 0.005", "step = 0.0"), (), ["step = 0.0 must be positive"]),
    ("zero step on the command line", SIM1, None, ("--step", "0"), ["error: --step 0.0 must be positive"]),
    # the FMU that refused first is named with its own message; the ones its NaN outputs upset come after
    ("unknown law, closed loop", R2R, None, ("--set", "steering.law=99"),
     ["scenario.toml: FMU steering (SteeringLaw) rejected its set-up: steering (SteeringLaw), evaluating outputs at "
      "t = 0: law = 99: unknown steering law 99"]),
    ("negative wheel momentum, open loop", SIM1, None, ("--set", "array.h_wheel=-1,-1,-1,-1"), [CMG_REFUSED]),
    ("negative wheel momentum, closed loop", R2R, None, ("--set", "array.h_wheel=-1,-1,-1,-1"), [CMG_REFUSED]),
    ("infinite stop", SIM1, None, ("--stop", "inf"), ["error: --stop inf must be finite"]),
    ("too many steps", SIM1, None, ("--stop", "1e12"), ["error: --stop 1000000000000.0 makes the run", "at most"]),
    ("step longer than the run", SIM1, None, ("--step", "10"),
     ["error: --step 10.0 is longer than the run from 0 to 4 s"]),
    ("step that does not divide the run", SIM1, None, ("--step", "0.3"),
     ["error: --step 0.3 does not divide the run from 0 to 4 s"]),
    ("file step that does not divide the run", SIM1, ("step = 0.005", "step = 0.003"), (),
     ["scenario.toml:14: step = 0.003 does not divide the run from 0 to 4 s"]),
    ("huge initial rate", R2R,
     ('"spacecraft.omega0" = [0.0, 0.0, 0.0]', '"spacecraft.omega0" = [1e200, 0.0, 0.0]'), (),
     ["FMU spacecraft (Spacecraft) rejected its set-up", "omega0 = [1e+200, 0.0, 0.0] is too large"]),
    ("stop before start", SIM1, ("stop_time = 4.0", "stop_time = -1.0"), (), ["stop_time = -1.0 must be after start_time = 0.0"]),
    ("missing FMU", SIM1, ('cmg = "CmgArray"', 'cmg = "nowhere/CmgArray.fmu"'), (), ["instance cmg: no FMU at", "nowhere/CmgArray.fmu"]),
    ("zero quaternion", R2R, None, ("--set", "spacecraft.q0=0,0,0,0"), ["q0 = [0.0, 0.0, 0.0, 0.0] has norm 0 and cannot be normalized"]),
    ("singular inertia", R2R, ('"spacecraft.I" = [[15.0, 0.0, 0.0], [0.0, 12.0, 0.0], [0.0, 0.0, 10.0]]',
                              '"spacecraft.I" = [[15.0, 0.0, 0.0], [0.0, 12.0, 0.0], [0.0, 0.0, 0.0]]'), (),
     ["inertia I", "is not positive definite"]),
    ("unknown law name in --set", SIM1, None, ("--set", "steering.law=four"),
     ["law = 'four' is none of its choices (choose one of: 0 pseudoinverse"]),
    ("negative checkpoint period", SIM1, None, ("--checkpoint-every", "-1"), ["--checkpoint-every -1.0 must be positive"]),
    # what result.csv holds
    ("output interval that is no whole number of steps", SIM1, ("[inputs]", "[output]\ninterval = 0.012\n\n[inputs]"),
     (), ["scenario.toml:31: [output] interval = 0.012 is not a whole multiple of the communication step, "
          "step = 0.005 in [experiment] (2.4 steps)"]),
    ("output interval shorter than the step", SIM1, ("[inputs]", "[output]\ninterval = 0.001\n\n[inputs]"), (),
     ["[output] interval = 0.001 is not a whole multiple of the communication step"]),
    ("--output-interval against the file's step", SIM1, None, ("--output-interval", "0.0125"),
     ["scenario.toml:14: --output-interval 0.0125 is not a whole multiple of the communication step, step = 0.005 "
      "in [experiment] (2.5 steps)"]),
    ("--output-interval against --step", SIM1, None, ("--step", "0.01", "--output-interval", "0.025"),
     ["error: --output-interval 0.025 is not a whole multiple of the communication step, --step 0.01 (2.5 steps)"]),
    ("zero --output-interval", SIM1, None, ("--output-interval", "0"),
     ["--output-interval 0.0 must be a positive number of seconds"]),
    ("a --variables pattern that matches nothing", SIM1, None, ("--variables", "cmg.gimbal_angle,cmg.gimbal_angel"),
     ["--variables 'cmg.gimbal_angel' matches no input or output; the variables are steering.torque_cmd,"]),
    ("an [output] variables pattern that matches nothing", SIM1,
     ("[inputs]", '[output]\nvariables = ["cmg.*", "spacecraft.*"]\n\n[inputs]'), (),
     ["scenario.toml:31: [output] variables: 'spacecraft.*' matches no input or output"]),
    ("[output] variables that is not a list", SIM1, ("[inputs]", '[output]\nvariables = "cmg.*"\n\n[inputs]'), (),
     ["scenario.toml:31: [output] variables must be a non-empty list of patterns"]),
    ("an unknown [output] key", SIM1, ("[inputs]", '[output]\nevery = 0.1\n\n[inputs]'), (),
     ["scenario.toml:31: unknown key 'every' in [output]; expected interval or variables"]),
    ("the record key, which was never read", SIM1, ("[experiment]", 'record = ["*"]\n\n[experiment]'), (),
     ["scenario.toml:11: record is not a scenario key; choose the columns of result.csv with [output] variables"]),
    # --set of an input
    ("--set of a connected input", R2R, None, ("--set", "steering.torque_cmd=1,0,0"),
     ["error: --set steering.torque_cmd: steering.torque_cmd[1] is connected ('spacecraft.torque_cmd -> "
      "steering.torque_cmd' in ", "only an unconnected one can be set"]),
    ("--set of an element of a connected input", R2R, None, ("--set", "steering.torque_cmd[2]=1"),
     ["error: --set steering.torque_cmd[2]: steering.torque_cmd[2] is connected"]),
    ("--set of an input with too few values", SIM1, None, ("--set", "steering.torque_cmd=1,0"),
     ["error: --set steering.torque_cmd: 3 value(s) needed, got 2"]),
    ("--set of an input to a name", SIM1, None, ("--set", "steering.torque_cmd=big"),
     ["error: --set steering.torque_cmd: times and values must be numbers"]),
    ("--set of a non-finite input", SIM1, None, ("--set", "steering.torque_cmd[1]=nan"),
     ["error: --set steering.torque_cmd[1]: times and values must be finite"]),
]


@pytest.mark.parametrize("name,text,edit,extra,expect", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_a_one_line_error_with_exit_status_2(fmu_dir, tmp_path, name, text, edit, extra, expect):
    scen = tmp_path / "scenario.toml"
    scen.write_text(edited(text, *edit) if edit else text)
    r = cmgsim("run", scen, "--fmus", fmu_dir, "--out", tmp_path / "out", *extra)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    for e in expect:
        assert e in r.stderr, r.stderr


@pytest.mark.parametrize("kind,expect", [("truncated", "is not a readable FMU"), ("not a zip", "is not a readable FMU"),
                                         ("guid", "does not match the GUID its binary and resources were built with")])
def test_a_broken_fmu_file_is_named(fmu_paths, fmu_dir, tmp_path, kind, expect):
    broken = bad_fmu(kind, fmu_paths, tmp_path)
    scen = tmp_path / "scenario.toml"
    scen.write_text(edited(SIM1, 'cmg = "CmgArray"', f'cmg = "{broken}"'))
    r = cmgsim("run", scen, "--fmus", fmu_dir, "--out", tmp_path / "out")
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert "instance cmg" in r.stderr and expect in r.stderr, r.stderr


def test_fmus_naming_a_file_is_a_one_line_error(tmp_path):
    file = tmp_path / "some.fmu"
    file.write_text("not a folder\n")
    r = cmgsim("run", SCEN / "sim1_constant_torque.toml", "--fmus", file, "--out", tmp_path / "out")
    assert r.returncode == 2 and r.stderr.strip() == f"cmgsim: error: {file} is a file, not a folder for the FMUs"


@pytest.mark.parametrize("dt,expect", [
    ("0", "--dt 0.0 must be a positive number of seconds"),
    ("-1", "--dt -1.0 must be a positive number of seconds"),
    ("10", f"{SCEN / 'sim1_constant_torque.toml'}: the RK4 step (--dt) 10.0 s does not divide the communication "
           "step 0.005 s"),
    ("0.003", f"{SCEN / 'sim1_constant_torque.toml'}: the RK4 step (--dt) 0.003 s does not divide the "
              "communication step 0.005 s")])
def test_reference_refuses_a_step_that_is_no_step_and_keeps_the_figure(fmu_dir, tmp_path, dt, expect):
    figure = tmp_path / "sim1_constant_torque_scaled_null_motion.png"
    figure.write_bytes(b"the last good figure")
    r = cmgsim("reference", "sim1", "--dt", dt, "--out", tmp_path, "--fmus", fmu_dir)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert r.stderr.startswith(f"cmgsim: error: {expect}"), r.stderr
    assert figure.read_bytes() == b"the last good figure"


def test_a_bug_shows_as_a_bug_with_exit_status_1_and_the_traceback_in_a_file(monkeypatch, capsys):
    """An exception that is not a UserError (here a ValueError) is cmgsim's fault, not the user's."""
    from orchestrator import cli

    def broken(args):
        raise ValueError("an internal slip")
    monkeypatch.setattr(cli, "cmd_env", broken)
    assert cli.main(["env"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("cmgsim: internal error (a bug in cmgsim")
    assert "ValueError: an internal slip" in err
    path = Path(err.rsplit("the traceback is in ", 1)[1])
    text = path.read_text()
    path.unlink()
    assert "Traceback (most recent call last)" in text and "in broken" in text


def test_debug_shows_the_traceback(fmu_dir, tmp_path):
    r = cmgsim("--debug", "run", SCEN / "sim1_constant_torque.toml", "--fmus", fmu_dir, "--step", "0")
    assert r.returncode != 0 and "Traceback" in r.stderr and "must be positive" in r.stderr
