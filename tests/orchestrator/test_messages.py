"""What a user's usual mistakes get (issue 27): a name's spelling forgiven or the nearest suggested,
the unit said, the valid keys listed, a negative list taken, one exit status for a stop."""
import json
import re

import pytest

from orchestrator.cli import STOPPED, format_summary, main
from orchestrator.errors import did_you_mean
from orchestrator.run import run_scenario
from orchestrator.scenario import ScenarioError, load_scenario, parse_set
from orchestrator.wiring import named_value
from support import SCEN, cmgsim

SIM1 = (SCEN / "sim1_constant_torque.toml").read_text()
R2R = (SCEN / "rest_to_rest.toml").read_text()


def error_of(capsys, *argv):
    """(exit status, stderr) of the command line run in-process."""
    status = main([str(a) for a in argv])
    return status, capsys.readouterr().err


@pytest.mark.parametrize("argv,expect", [
    (["singularity", "classify", "--sigma", "-90,0,90,0", "--deg"], "type elliptic"),    # (-90, 0, 90, 0) deg
    (["singularity", "classify", "--sigma", "-1,0,1,0"], "type nonsingular"),
])
def test_a_list_that_starts_with_a_minus_sign_is_taken(capsys, argv, expect):
    assert main(argv) == 0
    assert expect in capsys.readouterr().out


def test_plan_takes_start_angles_that_start_with_a_minus_sign(capsys):
    assert main(["plan", "--torque", "1", "0", "0", "--sigma0", "-45,45,-45,45", "--deg", "--max-arc", "0.1"]) == 0
    assert "from sigma0 = (-45.00, 45.00, -45.00, 45.00) deg" in capsys.readouterr().out


@pytest.mark.parametrize("text,code", [("dsea", 8), ("DSEA", 8), ("scaled null motion", 4),
                                       ("Scaled-Null-Motion", 4), ("'dsea'", 8), ("8", 8)])
def test_a_law_name_is_forgiven_its_case_spaces_and_hyphens(text, code):
    _, value = parse_set(f"steering.law={text}")
    assert named_value("SteeringLaw", "law", value) == code


def test_a_misspelt_law_name_gets_the_nearest_and_every_choice():
    with pytest.raises(ValueError) as info:
        named_value("SteeringLaw", "law", "dsae")
    assert str(info.value).startswith("law = 'dsae' is none of its choices; did you mean 'dsea'? (choose one of: "
                                      "0 pseudoinverse, 1 sr_inverse,")
    assert did_you_mean("zzz", ["dsea", "odsr"]) == ""            # nothing near: no guess


def test_a_law_name_of_several_words_reaches_the_run(fmu_dir, tmp_path):
    r = cmgsim("run", SCEN / "sim1_constant_torque.toml", "--set", "steering.law=Pseudo Inverse", "--stop", "0.1",
               "--fmus", fmu_dir, "--out", tmp_path)
    assert r.returncode == 2 and "did you mean 'pseudoinverse'?" in r.stderr and "Traceback" not in r.stderr
    r = cmgsim("run", SCEN / "sim1_constant_torque.toml", "--set", "steering.law=Scaled Null Motion", "--stop",
               "0.1", "--fmus", fmu_dir, "--out", tmp_path)
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "summary.json").read_text())["parameters"]["steering.law"] == 4


def write(tmp_path, text, old, new):
    assert old in text
    path = tmp_path / "scenario.toml"
    path.write_text(text.replace(old, new))
    return path


def test_a_step_of_whole_seconds_says_the_unit(tmp_path, fmu_dir, capsys):
    status, err = error_of(capsys, "run", write(tmp_path, R2R, "step = 0.01", "step = 10"), "--fmus", fmu_dir)
    assert status == 2 and re.search(r"scenario.toml:\d+: step = 10.0 s is longer than a steering law's step can "
                                     r"be \(at most 1 s\): the step is in seconds, 10 ms is 0.01", err), err
    status, err = error_of(capsys, "run", SCEN / "rest_to_rest.toml", "--step", "10", "--fmus", fmu_dir)
    assert status == 2 and "--step 10.0 s is longer than a steering law's step can be" in err, err


@pytest.mark.parametrize("how", ["--set", "file"])
def test_an_angle_in_degrees_is_named_as_such(tmp_path, fmu_dir, capsys, how):
    if how == "--set":
        status, err = error_of(capsys, "run", SCEN / "rest_to_rest.toml", "--set", "array.skew_angle=54.74",
                               "--fmus", fmu_dir)
    else:
        status, err = error_of(capsys, "run", write(tmp_path, R2R, "[array]\n", "[array]\nskew_angle = 54.74\n"),
                               "--fmus", fmu_dir)
    assert status == 2, err
    assert ("skew_angle = 54.74 rad is outside its range [0, 1.5708] rad; it looks like degrees: 54.74 deg is "
            "0.9553932325 rad") in err


def test_a_folder_for_a_scenario_names_the_scenarios_in_it(capsys):
    status, err = error_of(capsys, "run", SCEN)
    assert status == 2 and f"{SCEN} is a folder; give one scenario file in it, e.g. {SCEN}/" in err
    assert "rest_to_rest.toml" in err


def test_an_unknown_key_lists_the_valid_ones_and_the_nearest(tmp_path):
    with pytest.raises(ScenarioError) as info:
        load_scenario(write(tmp_path, SIM1, "stop_time = ", "stoptime = "))
    assert re.search(r"scenario.toml:\d+: unknown key 'stoptime' in \[experiment\]; did you mean 'stop_time'\?; "
                     r"expected one of start_time, stop_time, step, master", str(info.value)), str(info.value)
    with pytest.raises(ScenarioError, match="unknown key 'parameter'; did you mean 'parameters'[?]; expected one of"):
        load_scenario(write(tmp_path, SIM1, "[parameters]", "[parameter]"))


def test_every_stop_has_one_exit_status_and_a_stop_without_checkpoints_says_how_to_resume(fmu_dir, tmp_path,
                                                                                          monkeypatch, capsys):
    from orchestrator import run as run_module
    assert STOPPED == 130

    def stopped(*args, **kwargs):          # the run as stopped by a signal after 10 steps
        calls = iter(range(10**6))
        return run_scenario(*args, **{**kwargs, "stop": lambda: "signal 2" if next(calls) >= 10 else None})
    monkeypatch.setattr(run_module, "run_scenario", stopped)
    status, err = error_of(capsys, "run", SCEN / "sim1_constant_torque.toml", "--fmus", fmu_dir, "--out", tmp_path)
    assert status == STOPPED
    assert "interrupted by signal 2 at t = 0.05 s" in err and "--checkpoint-every T can be resumed" in err


def test_the_summary_keeps_values_apart_from_formulas_and_says_why_reach_is_not_scored(fmu_dir, tmp_path):
    open_loop = run_scenario(SCEN / "sim1_constant_torque.toml", [], tmp_path / "a", fmu_dir=fmu_dir, stop_time=0.5,
                             figures=False, compare_reference=False)
    text = format_summary(open_loop.summary, tmp_path / "a")
    assert re.search(r"\n  min m_rel [0-9.]+ \(m / h_ref\^3\) at t = [0-9.]+ s;", text), text
    assert re.search(r"envelope reached along the request: [0-9.]+ of the envelope", text), text
    closed = run_scenario(SCEN / "rest_to_rest.toml", [], tmp_path / "b", fmu_dir=fmu_dir, stop_time=0.5,
                          figures=False, compare_reference=False)
    assert closed.summary["envelope_reached"] is None
    assert ("envelope reached along the request: not scored (the request takes more than 20 directions)"
            in format_summary(closed.summary, tmp_path / "b"))
