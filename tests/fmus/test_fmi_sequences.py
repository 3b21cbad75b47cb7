"""FMI call sequences as a tool user's host makes them: fmpy's low-level API in processes that import no
cmgsim code (tests/fmus/fmi_host.py), a plain C master (tests/fmus/c_master.c), each risky case in a
process of its own so that a crash is a failure.  What they hold the FMUs to: the FMI 2.0
co-simulation state machine (fmus/lifecycle.py), refusals that change nothing, failures as the
standard says, serialized states checked for whose they are, and a clean exit in any host."""
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fmus import lifecycle

HOST = Path(__file__).with_name("fmi_host.py")
MODELS = ("CmgArray", "SteeringLaw", "Spacecraft")
#: inputs that move each model, and a vector variable of its state, for the cases below
INPUTS = {"CmgArray": {"gimbal_rate_cmd[1]": 0.3, "gimbal_rate_cmd[3]": -0.2},
          "SteeringLaw": {"torque_cmd[1]": 0.4, "torque_cmd[2]": 0.1, "gimbal_angle[2]": 0.3},
          "Spacecraft": {"h_cmg[1]": 0.5, "torque_cmg[1]": 0.1}}
VECTOR = {"CmgArray": "gimbal_angle", "SteeringLaw": "gimbal_rate_cmd", "Spacecraft": "q"}
#: a parameter value each model's configure refuses when initialization ends (the error state)
BAD_PARAMETER = {"CmgArray": {"h_wheel[1]": -1.0}, "SteeringLaw": {"law": 99}, "Spacecraft": {"k": -1.0}}


def host(case: str, fmu: Path, args: dict | None = None, timeout: float = 600) -> dict:
    """Run a case of fmi_host.py in a fresh process; its JSON, after checking that it exited cleanly and
    imported nothing of cmgsim's."""
    r = subprocess.run([sys.executable, str(HOST), case, str(fmu), json.dumps(args or {})], capture_output=True,
                       text=True, timeout=timeout, cwd=fmu.parent)
    assert r.returncode == 0, f"{case} on {fmu.name}: exit status {r.returncode}\n{r.stderr[-3000:]}"
    result = json.loads(r.stdout.splitlines()[-1])
    assert result.pop("imported") == [], result
    return result


@pytest.mark.parametrize("model", MODELS)
def test_lifecycles_twice_reset_and_two_live_instances_give_the_same_rows(fmu_paths, model):
    runs = host("lifecycles", fmu_paths[model], {"steps": 40, "inputs": INPUTS[model]})["runs"]
    assert len(runs) == 5 and all(r == runs[0] for r in runs[1:])
    assert any(runs[0][0]) and (runs[0][-1] != runs[0][0] or model == "SteeringLaw")   # the inputs moved it


@pytest.mark.parametrize("model", MODELS)
def test_a_state_rewinds_the_instance_and_moves_into_a_fresh_one_exactly(fmu_paths, model):
    r = host("states", fmu_paths[model], {"steps": 30, "inputs": INPUTS[model]})
    assert r["rewound"] == r["plain"] and r["moved"] == r["plain"]
    words = r["header"].split()
    assert words[:3] == [lifecycle.STATE_MAGIC, str(lifecycle.STATE_FORMAT), model]
    assert lifecycle.STATES[int(words[4])] == "step complete"


@pytest.mark.parametrize("model", MODELS)
def test_a_serialized_state_that_is_not_this_fmus_is_refused_and_changes_nothing(fmu_paths, model, tmp_path):
    other = next(m for m in MODELS if m != model)
    blob = tmp_path / "other.state"
    host("serialized", fmu_paths[other], {"out": str(blob)})
    r = host("foreign_states", fmu_paths[model], {"steps": 20, "inputs": INPUTS[model], "vector": VECTOR[model],
                                                  "other_blob": str(blob)})
    why = {   # at fmi2DeSerializeFMUstate (the front reads the header), else at fmi2SetFMUstate (the slave)
        "garbage": ("deserialize", "are not a serialized state of a cmgsim FMU"),
        "empty": ("deserialize", "the 0 bytes are not a serialized state"),
        "json": ("deserialize", "the 2 bytes are not a serialized state"),
        "truncated": ("deserialize", "truncated or altered: its header gives"),
        "other_fmu": ("deserialize", f"a serialized state of {other} with GUID"),
        "other_version": ("deserialize", "of format version 99: this FMU reads version 1"),
        "other_guid": ("deserialize", "not of this FMU"),
        "not_json": ("set", "the serialized state cannot be read"),
        "wrong_shape": ("set", f"its {VECTOR[model]} has the shape"),
        "missing_variable": ("set", f"it has no variable {VECTOR[model]}"),
        "not_a_table": ("set", "the serialized state is not a table"),
    }
    for name, (where, text) in why.items():
        seen = r["seen"][name]
        status = seen["deserialize"] if where == "deserialize" else seen["set"]
        assert status == 3 and (where == "set") == (seen["deserialize"] == 0), (name, seen)
        refusals = [m for s, cat, m in seen["messages"] if s == 3 and cat == lifecycle.REFUSED]
        assert len(refusals) == 1 and text in refusals[0] and "changes nothing" in refusals[0], (name, seen)
    assert r["rows"] == r["expected"]              # and the instance went on as if none of it had happened


@pytest.mark.parametrize("model", MODELS)
def test_every_illegal_call_is_refused_naming_it_and_the_state_and_changes_nothing(fmu_paths, model):
    """Each FMI call in each state a host reaches by legal calls (step failed: the next test): a call
    fmus/lifecycle.py does not allow there returns fmi2Error with a message naming the call and the
    state, and the instance is still in that state."""
    states = ["instantiated", "initialization mode", "step complete", "terminated", "error"]
    allowed = {s: [call for call, where in lifecycle.ALLOWED.items() if s in where] for s in states}
    r = host("illegal_calls", fmu_paths[model], {"states": states, "allowed": allowed,
                                                 "bad_parameter": BAD_PARAMETER[model]})
    seen = r["seen"]
    probed = {call for call in lifecycle.ALLOWED} - {"fmi2FreeInstance", "fmi2Reset", "fmi2SetFMUstate",
                                                     "fmi2FreeFMUstate", "fmi2SerializedFMUstateSize",
                                                     "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate"}
    assert {x["call"] for x in seen} == probed
    illegal = [x for x in seen if x["call"] not in allowed[x["state"]]]
    assert len(illegal) == sum(len(probed - set(allowed[s])) for s in states) == 57
    for x in illegal:
        refusal = lifecycle.refusal(x["call"], x["state"])
        assert x["status"] == 3 and x["same"] is True, x
        assert [m for s, _, m in x["messages"]] and x["messages"][0][2].startswith(refusal), x
    # the standard's own words, independently of the table: a few calls that FMI 2.0 forbids
    forbidden = {("instantiated", "fmi2DoStep"), ("instantiated", "fmi2GetReal"), ("terminated", "fmi2DoStep"),
                 ("terminated", "fmi2SetReal"), ("initialization mode", "fmi2DoStep"), ("error", "fmi2DoStep"),
                 ("error", "fmi2Terminate"), ("step complete", "fmi2EnterInitializationMode")}
    assert forbidden <= {(x["state"], x["call"]) for x in illegal}


def test_a_failed_step_keeps_the_values_of_its_start_and_allows_what_the_standard_allows(fmu_paths):
    """A disturbance that overflows the Spacecraft's momentum: fmi2Discard, fmi2Terminated true,
    fmi2LastSuccessfulTime the step's start, the outputs those of that time (not NaN); then
    fmi2DoStep and fmi2SetReal are illegal, fmi2GetFMUstate, fmi2Terminate, fmi2SetFMUstate and
    fmi2Reset work, and after the reset the instance runs as a fresh one."""
    r = host("step_failed", fmu_paths["Spacecraft"], {"inputs": INPUTS["Spacecraft"],
                                                      "huge": {"torque_ext[1]": 1e308}})
    assert r["status"] == 2 and r["terminated"] is True and r["last_successful_time"] == pytest.approx(0.1)
    assert any(s == 3 and "overflowed over the step" in m for s, _, m in r["messages"]), r["messages"]
    assert r["after"] == r["before"] and all(map(math.isfinite, r["after"]))
    assert r["step_again"] == 3 and r["set_input"] == 3
    assert all("in state step failed" in m for _, _, m in r["again_messages"]) and len(r["again_messages"]) == 2
    assert (r["terminate"], r["restore"]) == (0, 0)
    fresh = host("long_run", fmu_paths["Spacecraft"], {"inputs": INPUTS["Spacecraft"], "steps": 10})
    assert r["after_reset"] == fresh["last"]


@pytest.mark.parametrize("model,refused", [
    ("CmgArray", {"nan input": {"gimbal_rate_cmd[2]": math.nan}, "inf input": {"gimbal_rate_cmd[1]": -math.inf},
                  "fixed parameter": {"h_wheel[1]": 1.1}, "another fixed one": {"gimbal_rate_max": 2.0}}),
    ("SteeringLaw", {"nan input": {"torque_cmd[3]": math.nan}, "fixed parameter": {"h_wheel[1]": 1.1},
                     "fixed law": {"law": 0}, "tunable out of range": {"dsea_sv_acp": -1.0},
                     "tunable not finite": {"mu": math.inf}}),
    ("Spacecraft", {"nan input": {"h_cmg[2]": math.nan}, "fixed parameter": {"I[1,1]": 20.0},
                    "tunable out of range": {"k": -2.0}, "tunable vector out of range": {"K[2]": 0.0}}),
])
def test_values_an_fmu_will_not_take_are_refused_at_the_set_and_change_nothing(fmu_paths, model, refused):
    """fmi2Error at the set itself, a message at error level naming the variable, the value not stored,
    and the instance steps on exactly as one that never saw the call."""
    r = host("values", fmu_paths[model], {"steps": 20, "inputs": INPUTS[model], "refused": refused})
    for label, values in refused.items():
        seen = r["seen"][label]
        name = next(iter(values))
        assert seen["status"] == 3 and seen["kept"], (label, seen)
        assert len(seen["messages"]) == 1 and name in seen["messages"][0][2], (label, seen)
        assert seen["messages"][0][:2] == [3, lifecycle.REFUSED], (label, seen)
    assert r["rows"] == r["expected"]
    assert "fixed parameter: it can be set only before fmi2ExitInitializationMode" in \
        r["seen"]["fixed parameter"]["messages"][0][2]


@pytest.mark.parametrize("model,change", [
    ("Spacecraft", {"k": 3.5, "K[2]": 4.0}),
    ("SteeringLaw", {"dsea_d0": 1.0, "rate_norm_max": 0.3}),
])
def test_a_tunable_parameter_changed_between_steps_applies_at_once(fmu_paths, model, change):
    """Set right after initialization it gives the rows of an instance that started with it; set
    mid-run it changes the rows from there on and not before."""
    r = host("tuned", fmu_paths[model], {"steps": 40, "inputs": INPUTS[model], "change": change})
    assert r["late"] == r["early"] and r["early"] != r["plain"]
    assert r["mid"][:20] == r["plain"][:20] and r["mid"][20:] != r["plain"][20:]


def test_the_tunable_parameters_are_the_gains(fmu_paths):
    """variability="tunable" in the model descriptions: the steering laws' gains and thresholds and the
    controller's gains; the hardware, the law, the inertia and the initial and target attitudes are fixed."""
    from fmpy import read_model_description
    tunable = {m: {v.name.split("[")[0] for v in read_model_description(str(fmu_paths[m])).modelVariables
                   if v.variability == "tunable"} for m in MODELS}
    from cmgphysics.steering import PARAMETERS
    assert tunable == {"CmgArray": set(), "SteeringLaw": {p.name for p in PARAMETERS}, "Spacecraft": {"k", "K"}}


@pytest.mark.parametrize("model", MODELS)
def test_500_instantiate_free_cycles_keep_the_memory_flat(fmu_paths, model):
    """From the 100th instance to the 500th the resident set grows by what pythonfmu 0.7 itself keeps per
    fmi2Instantiate (here 2.3-3.1 kB: the FMU script run again, a sys.path entry, which a plain host does
    not prune), under 8 kB an instance; a slave class kept per instance (17 kB, the leak
    orchestrator/build.py's one-line script removed) exceeds it."""
    rss = host("cycles", fmu_paths[model], {"n": 500})["rss_kb"]
    growth = rss[-1] - rss[0]
    assert growth < 400 * 8, f"{model}: resident set grew by {growth} kB over 400 instances ({rss})"


def test_a_long_run_stays_finite(fmu_paths):
    r = host("long_run", fmu_paths["CmgArray"], {"inputs": {"gimbal_rate_cmd[1]": 0.5, "gimbal_rate_cmd[2]": -0.7},
                                                "steps": 100_000})
    assert r["finite"] and r["last"][0] == pytest.approx(0.5 * 1000.0, rel=1e-9)


# ------------------------------------------------------------------ a clean exit in any host
def _plain_exits(fmu: Path, runs: int, steps: int) -> list:
    """The plain fmpy sequence's exit statuses and what it wrote to stderr, ``runs`` processes two at a time."""
    results = []
    for first in range(0, runs, 2):
        procs = [subprocess.Popen([sys.executable, str(HOST), "plain_exit", str(fmu), json.dumps({"steps": steps})],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=fmu.parent)
                 for _ in range(min(2, runs - first))]
        results += [(p.wait(timeout=600), p.stderr.read()) for p in procs]
    return results


@pytest.mark.slow
def test_a_plain_fmpy_host_exits_cleanly_30_times(fmu_paths):
    """The sequence that aborted in 5 of 10 runs with pythonfmu 0.7's double free at exit ("corrupted
    double-linked list"): instantiate, 5000 steps, fmi2Reset, initialize again, terminate, free, exit."""
    results = _plain_exits(fmu_paths["SteeringLaw"], 30, 5000)
    bad = [(rc, err[-300:]) for rc, err in results if rc != 0 or "corrupted" in err]
    assert not bad, f"{len(bad)} of 30 exits failed: {bad[:3]}"


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
def test_valgrind_sees_no_invalid_access_at_exit(fmu_paths, tmp_path):
    """At exit pythonfmu 0.7 read and released its interpreter state's control block after the exit
    handlers had freed it (valgrind: an invalid read in finalizePythonInterpreter); the front releases it
    first (fmus/native/fmi2_front.c).  valgrind's reports of the dynamic loader's own string reads at
    dlopen (is_dst) are not about exit and are left aside."""
    log = tmp_path / "valgrind.txt"
    r = subprocess.run(["valgrind", f"--log-file={log}", sys.executable, str(HOST), "plain_exit",
                        str(fmu_paths["SteeringLaw"]), json.dumps({"steps": 20})], capture_output=True, text=True,
                       timeout=900, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    records = log.read_text().split("\n==")
    errors = [rec for rec in records if "Invalid" in rec or "freed" in rec]
    at_exit = [rec for rec in errors if any(w in rec for w in ("exit", "_dl_fini", "finalizePythonInterpreter"))]
    assert not at_exit, at_exit[:2]


def _c_master(tmp_path: Path) -> Path:
    import fmpy
    cc = os.environ.get("CC") or "cc"
    exe = tmp_path / "c_master"
    subprocess.run([cc, "-std=c99", "-O1", f"-I{Path(fmpy.__file__).parent / 'c-code'}",
                    str(Path(__file__).with_name("c_master.c")), "-o", str(exe), "-ldl"], check=True)
    return exe


@pytest.mark.parametrize("model", MODELS)
def test_a_plain_c_master_exits_cleanly_with_and_without_dlclose(fmu_paths, model, tmp_path):
    """Two instances in turn, each through a whole lifecycle with fmi2Reset, in a C process with the
    environment `cmgsim env` prints; 10 runs, half of them dlclosing the binary before exit: every one
    exits 0 (pythonfmu 0.7 alone: "free(): corrupted unsorted chunks", SIGABRT, in every run)."""
    import zipfile

    from fmpy import read_model_description
    from orchestrator.hostenv import host_environment
    exe = _c_master(tmp_path)
    folder = tmp_path / model
    with zipfile.ZipFile(fmu_paths[model]) as z:
        z.extractall(folder)
    guid = read_model_description(str(fmu_paths[model])).guid
    env = {**os.environ, **host_environment()}
    for run in range(10):
        r = subprocess.run([str(exe), str(folder / "binaries" / "linux64" / f"{model}.so"),
                            (folder / "resources").as_uri(), guid, "2", "200", str(run % 2)], env=env,
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 0 and r.stdout.strip() == "ok", f"run {run}: {r.returncode} {r.stderr[-1500:]}"
