"""A tool user's FMI host: fmpy's low-level API (fmpy.fmi2.FMU2Slave) and nothing of cmgsim, run by
tests/fmus/test_fmi_sequences.py in a process of its own per case, so that a crash is a failure.

    python fmi_host.py CASE FMU [JSON]

prints one line of JSON: what the case saw (statuses, messages, values); the test judges it.  The
process ends by checking that it imported no module of cmgsim's (the FMUs' bundled copies have names
of their own: orchestrator/build.py).
"""
import json
import math
import shutil
import sys

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy import calloc, free

LOG = []        # (instance, status, category, message) of every message, whichever callback it came through


def _logger(env, name, status, category, message):
    LOG.append(((name or b"").decode(), int(status), (category or b"").decode(), (message or b"").decode()))


CALLBACKS = fmi2CallbackFunctions()
CALLBACKS.logger = fmi2CallbackLoggerTYPE(_logger)
CALLBACKS.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
CALLBACKS.freeMemory = fmi2CallbackFreeMemoryTYPE(free)

PATH = sys.argv[2]
MD = read_model_description(PATH)
VR = {v.name: v.valueReference for v in MD.modelVariables}
TYPE = {v.name: v.type for v in MD.modelVariables}
OUTPUTS = [v.name for v in MD.modelVariables if v.causality == "output" and v.type == "Real"]
UNZIPPED = extract(PATH)
_count = 0


def new(logging_on=False):
    """An instantiated FMU2Slave, under a name of its own."""
    global _count
    _count += 1
    fmu = FMU2Slave(guid=MD.guid, unzipDirectory=UNZIPPED, modelIdentifier=MD.coSimulation.modelIdentifier,
                    instanceName=f"host{_count}")
    fmu.instantiate(callbacks=CALLBACKS, loggingOn=logging_on)
    return fmu


def status_of(call, *args):
    """(status, result) of an FMI call: fmpy raises for any status worse than fmi2Warning."""
    try:
        return 0, call(*args)
    except FMICallException as exc:
        return exc.status, None


def messages(fmu, since=0):
    return [(status, category, text) for name, status, category, text in LOG[since:] if name == fmu.instanceName]


def set_values(fmu, values: dict):
    for name, value in values.items():
        kind = TYPE[name]
        if kind == "Integer":
            fmu.setInteger([VR[name]], [int(value)])
        elif kind == "Boolean":
            fmu.setBoolean([VR[name]], [bool(value)])
        else:
            fmu.setReal([VR[name]], [float(value)])


def initialized(values=None, inputs=None):
    fmu = new()
    fmu.setupExperiment(startTime=0.0)
    set_values(fmu, values or {})
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    set_values(fmu, inputs or {})
    return fmu


def outputs(fmu):
    return fmu.getReal([VR[n] for n in OUTPUTS])


def run(fmu, steps, t0=0.0, h=0.01):
    """Step, reading the outputs after every step; the rows."""
    rows = []
    for k in range(steps):
        fmu.doStep(t0 + k * h, h)
        rows.append(outputs(fmu))
    return rows


def _free(fmu):
    fmu.freeInstance()


# ------------------------------------------------------------------ cases
def lifecycles(args):
    """Two whole lifecycles in turn in one process, then one with fmi2Reset in the middle, then two live
    instances stepped in turn: every run's rows."""
    runs = []
    for _ in range(2):
        fmu = initialized(inputs=args["inputs"])
        runs.append(run(fmu, args["steps"]))
        fmu.terminate()
        _free(fmu)
    fmu = initialized(inputs=args["inputs"])
    run(fmu, args["steps"] // 2)
    fmu.reset()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    set_values(fmu, args["inputs"])
    runs.append(run(fmu, args["steps"]))
    fmu.terminate()
    _free(fmu)
    a, b = initialized(inputs=args["inputs"]), initialized(inputs=args["inputs"])
    rows_a, rows_b = [], []
    for k in range(args["steps"]):
        a.doStep(k * 0.01, 0.01)
        b.doStep(k * 0.01, 0.01)
        rows_a.append(outputs(a))
        rows_b.append(outputs(b))
    runs += [rows_a, rows_b]
    for fmu in (a, b):
        fmu.terminate()
        _free(fmu)
    return {"runs": runs}


def states(args):
    """A state taken mid-run: restored in memory (rewinding the instance), and serialized into a fresh
    instance that never initialized; the rows after it, and the plain continuation's."""
    n, inputs = args["steps"], args["inputs"]
    fmu = initialized(inputs=inputs)
    run(fmu, n)
    state = fmu.getFMUstate()
    blob = fmu.serializeFMUstate(state)
    plain = run(fmu, n, t0=n * 0.01)
    fmu.setFMUstate(state)
    rewound = run(fmu, n, t0=n * 0.01)
    fmu.freeFMUstate(state)
    fresh = new()
    restored = fresh.deSerializeFMUstate(blob)
    fresh.setFMUstate(restored)
    fresh.freeFMUstate(restored)
    moved = run(fresh, n, t0=n * 0.01)
    for f in (fmu, fresh):
        f.terminate()
        _free(f)
    return {"plain": plain, "rewound": rewound, "moved": moved, "header": blob.split(b"\n", 1)[0].decode()}


def foreign_states(args):
    """Serialized states that are not this FMU's, or not whole: each refused at fmi2DeSerializeFMUstate or
    fmi2SetFMUstate with its status and messages; then the instance's rows, and those of an instance
    that saw none of it."""
    n, inputs = args["steps"], args["inputs"]
    fmu = initialized(inputs=inputs)
    run(fmu, n)
    state = fmu.getFMUstate()
    good = fmu.serializeFMUstate(state)
    fmu.freeFMUstate(state)
    header, payload = good.split(b"\n", 1)
    words = header.decode().split()
    reheader = lambda body, **w: (" ".join([*words[:5], str(len(body))]) if not w else
                                  " ".join(w.get(str(i), x) for i, x in enumerate(words))).encode() + b"\n" + body
    body = json.loads(payload)
    shape = dict(body, v=dict(body["v"], **{args["vector"]: body["v"][args["vector"]][:-1]}))
    missing = dict(body, v={k: v for k, v in body["v"].items() if k != args["vector"]})
    blobs = {
        "garbage": bytes(range(256)) * 3,
        "empty": b"",
        "json": b"{}",
        "truncated": good[:len(good) // 2],
        "other_fmu": open(args["other_blob"], "rb").read(),
        "other_version": reheader(payload, **{"1": "99"}),
        "other_guid": reheader(payload, **{"3": "{00000000-0000-0000-0000-000000000000}"}),
        "not_json": reheader(b"x" * len(payload)),
        "wrong_shape": reheader(json.dumps(shape).encode()),
        "missing_variable": reheader(json.dumps(missing).encode()),
        "not_a_table": reheader(b"[1, 2, 3]"),
    }
    seen = {}
    for name, blob in blobs.items():
        since = len(LOG)
        status, st = status_of(fmu.deSerializeFMUstate, blob)
        set_status = None
        if status == 0:
            set_status, _ = status_of(fmu.setFMUstate, st)
            fmu.freeFMUstate(st)
        seen[name] = {"deserialize": status, "set": set_status, "messages": messages(fmu, since)}
    rows = run(fmu, n, t0=n * 0.01)
    other = initialized(inputs=inputs)
    run(other, n)
    expected = run(other, n, t0=n * 0.01)
    for f in (fmu, other):
        f.terminate()
        _free(f)
    return {"seen": seen, "rows": rows, "expected": expected}


def serialized(args):
    """Write a serialized state of this FMU, initialized and stepped, to a file (for foreign_states)."""
    fmu = initialized()
    run(fmu, 3)
    state = fmu.getFMUstate()
    with open(args["out"], "wb") as f:
        f.write(fmu.serializeFMUstate(state))
    fmu.freeFMUstate(state)
    fmu.terminate()
    _free(fmu)
    return {}


def _to_state(state: str, bad_parameter: dict):
    """A fresh instance brought into ``state`` (fmus/lifecycle.py's names) the way a host does."""
    fmu = new()
    if state == "instantiated":
        return fmu
    fmu.setupExperiment(startTime=0.0)
    if state == "error":
        set_values(fmu, bad_parameter)
    fmu.enterInitializationMode()
    if state == "initialization mode":
        return fmu
    if state == "error":
        assert status_of(fmu.exitInitializationMode)[0] == 3
        return fmu
    fmu.exitInitializationMode()
    if state == "terminated":
        fmu.terminate()
    return fmu


def _probes(fmu):
    """Every FMI 2.0 call of a co-simulation FMU, with arguments a host might pass."""
    real = VR[OUTPUTS[0]]
    integer = next((VR[n] for n, t in TYPE.items() if t == "Integer"), None)
    inp = next(v.name for v in MD.modelVariables if v.causality == "input" and v.type == "Real")
    return {
        "fmi2SetDebugLogging": lambda: fmu.setDebugLogging(False, []),
        "fmi2SetupExperiment": lambda: fmu.setupExperiment(startTime=0.0),
        "fmi2EnterInitializationMode": lambda: fmu.enterInitializationMode(),
        "fmi2ExitInitializationMode": lambda: fmu.exitInitializationMode(),
        "fmi2Terminate": lambda: fmu.terminate(),
        "fmi2GetReal": lambda: fmu.getReal([real]),
        "fmi2GetInteger": lambda: fmu.getInteger([integer] if integer is not None else []),
        "fmi2GetBoolean": lambda: fmu.getBoolean([]),
        "fmi2GetString": lambda: fmu.getString([]),
        "fmi2SetReal": lambda: fmu.setReal([VR[inp]], [0.0]),
        "fmi2SetInteger": lambda: fmu.setInteger([], []),
        "fmi2SetBoolean": lambda: fmu.setBoolean([], []),
        "fmi2SetString": lambda: fmu.setString([], []),
        "fmi2GetFMUstate": lambda: fmu.freeFMUstate(fmu.getFMUstate()),
        "fmi2GetDirectionalDerivative": lambda: fmu.getDirectionalDerivative([real], [VR[inp]], [1.0]),
        "fmi2SetRealInputDerivatives": lambda: fmu.setRealInputDerivatives([VR[inp]], [1], [0.0]),
        "fmi2GetRealOutputDerivatives": lambda: fmu.getRealOutputDerivatives([real], [1]),
        "fmi2DoStep": lambda: fmu.doStep(0.0, 0.01),
        "fmi2CancelStep": lambda: fmu.cancelStep(),
        "fmi2GetStatus": lambda: fmu.getStatus(0),
        "fmi2GetRealStatus": lambda: fmu.getRealStatus(2),
        "fmi2GetIntegerStatus": lambda: fmu.getIntegerStatus(0),
        "fmi2GetBooleanStatus": lambda: fmu.getBooleanStatus(3),
        "fmi2GetStringStatus": lambda: fmu.getStringStatus(0),
    }


def _witness(fmu, state: str) -> bool:
    """Whether the instance is still in ``state``: a call only that state allows succeeds, or one it refuses
    is refused."""
    if state == "instantiated":
        return status_of(lambda: fmu.setupExperiment(startTime=0.0))[0] == 0
    if state == "initialization mode":
        return status_of(fmu.exitInitializationMode)[0] == 0
    if state == "step complete":
        return status_of(fmu.doStep, 0.0, 0.01)[0] == 0
    if state == "terminated":
        return status_of(fmu.terminate)[0] == 3 and status_of(fmu.getReal, [VR[OUTPUTS[0]]])[0] == 0
    if state == "error":
        return status_of(fmu.terminate)[0] == 3 and status_of(fmu.getReal, [VR[OUTPUTS[0]]])[0] == 0
    raise ValueError(state)


def illegal_calls(args):
    """Every call in every state a host can reach without a failing step: its status, its messages and
    whether the instance is still in that state after it."""
    seen = []
    for state in args["states"]:
        for call in _probes(None):
            fmu = _to_state(state, args["bad_parameter"])
            since = len(LOG)
            status, _ = status_of(_probes(fmu)[call])
            msgs = messages(fmu, since)
            same = _witness(fmu, state) if call not in args["allowed"][state] else None
            seen.append({"state": state, "call": call, "status": status, "messages": msgs, "same": same})
            _free(fmu)
    return {"seen": seen}


def step_failed(args):
    """A step that fails (an input that overflows the state): its status, fmi2Terminated and
    fmi2LastSuccessfulTime, the outputs after it against those before it, what each call then gets."""
    fmu = initialized(inputs=args["inputs"])
    run(fmu, 10)
    before = outputs(fmu)
    set_values(fmu, args["huge"])
    since = len(LOG)
    status, _ = status_of(fmu.doStep, 0.1, 0.01)
    out = {"status": status, "messages": messages(fmu, since), "before": before, "after": outputs(fmu),
           "terminated": fmu.getBooleanStatus(3), "last_successful_time": fmu.getRealStatus(2)}
    since = len(LOG)
    out["step_again"] = status_of(fmu.doStep, 0.11, 0.01)[0]
    out["set_input"] = status_of(set_values, fmu, {k: 0.0 for k in args["huge"]})[0]
    out["again_messages"] = messages(fmu, since)
    state = fmu.getFMUstate()
    out["terminate"] = status_of(fmu.terminate)[0]
    out["restore"] = status_of(fmu.setFMUstate, state)[0]
    fmu.freeFMUstate(state)
    fmu.reset()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    set_values(fmu, args["inputs"])
    out["after_reset"] = run(fmu, 10)[-1]
    _free(fmu)
    return out


def values(args):
    """Values a host may try: non-finite and huge inputs, out-of-range and fixed parameters after
    initialization, tunable ones changed between steps.  Each call's status and messages, and the rows
    after, against an instance that saw none of it."""
    n, inputs = args["steps"], args["inputs"]
    fmu, other = initialized(inputs=inputs), initialized(inputs=inputs)
    seen = {}
    for label, values in args["refused"].items():
        since = len(LOG)
        read = [fmu.getReal([VR[k]])[0] if TYPE[k] == "Real" else fmu.getInteger([VR[k]])[0] for k in values]
        status, _ = status_of(set_values, fmu, values)
        after = [fmu.getReal([VR[k]])[0] if TYPE[k] == "Real" else fmu.getInteger([VR[k]])[0] for k in values]
        seen[label] = {"status": status, "messages": messages(fmu, since), "kept": read == after}
    return {"seen": seen, "rows": run(fmu, n), "expected": run(other, n)}


def tuned(args):
    """A tunable parameter changed right after initialization against one given from the start, and
    changed mid-run against no change: the rows of each."""
    n, inputs, change = args["steps"], args["inputs"], args["change"]
    late = initialized(inputs=inputs)
    set_values(late, change)
    early = initialized(values=change, inputs=inputs)
    plain = initialized(inputs=inputs)
    mid = initialized(inputs=inputs)
    rows = {"late": run(late, n), "early": run(early, n)}
    rows["plain"] = run(plain, n)
    first = run(mid, n // 2)
    set_values(mid, change)
    rows["mid"] = first + run(mid, n - n // 2, t0=(n // 2) * 0.01)
    for f in (late, early, plain, mid):
        f.terminate()
        _free(f)
    return rows


def cycles(args):
    """fmi2Instantiate and fmi2FreeInstance ``n`` times, each instance initialized and stepped once: the
    resident set size (kB) after each hundred."""
    rss = []
    for k in range(args["n"]):
        fmu = initialized()
        fmu.doStep(0.0, 0.01)
        fmu.terminate()
        _free(fmu)
        if (k + 1) % 100 == 0:
            with open("/proc/self/status") as f:
                rss.append(next(int(line.split()[1]) for line in f if line.startswith("VmRSS:")))
    return {"rss_kb": rss}


def long_run(args):
    """One instance stepped ``steps`` times: the last row and whether every row was finite."""
    fmu = initialized(inputs=args["inputs"])
    finite, last = True, None
    for k in range(args["steps"]):
        fmu.doStep(k * 0.01, 0.01)
        last = outputs(fmu)
        finite = finite and all(map(math.isfinite, last))
    fmu.terminate()
    _free(fmu)
    return {"last": last, "finite": finite}


def plain_exit(args):
    """The issue's plain sequence (instantiate, ``steps`` steps, fmi2Reset, initialize again, terminate,
    free) and then the process's own exit: the test reads the exit status."""
    fmu = new()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    for k in range(args["steps"]):
        fmu.doStep(k * 0.01, 0.01)
    fmu.reset()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.terminate()
    _free(fmu)
    return {}


CASES = {f.__name__: f for f in (lifecycles, states, foreign_states, serialized, illegal_calls, step_failed, values,
                                 tuned, cycles, long_run, plain_exit)}

if __name__ == "__main__":
    result = CASES[sys.argv[1]](json.loads(sys.argv[3]) if len(sys.argv) > 3 else {})
    ours = sorted(m for m in sys.modules if m.split(".")[0] in ("cmgphysics", "fmus", "orchestrator"))
    result["imported"] = ours
    shutil.rmtree(UNZIPPED, ignore_errors=True)
    print(json.dumps(result))
