"""Scenarios: TOML files naming FMU instances, parameters, connections, inputs and the experiment.

A scenario looks like this (see scenarios/*.toml)::

    description = "..."
    connections = [
        "spacecraft.torque_cmd -> steering.torque_cmd",      # vector form: every element
        "cmg.gimbal_angle[1] -> steering.gimbal_angle[1]",   # element form
    ]

    [experiment]
    start_time = 0.0
    stop_time = 60.0
    step = 0.01
    master = "gauss-seidel"           # or "jacobi"

    [fmus]                            # instance name = built-in model name or a path to an .fmu
    cmg = "CmgArray"

    [array]                           # optional: the array, given once to the CmgArray and the steering law
    geometry = "roof6"                # a key of cmgphysics.kinematics.GEOMETRIES: CmgArray -> CmgArray_roof6 ...
    h_wheel = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]  # or total_momentum = 6.0: h_wheel = 6.0 / n for any n

    [parameters]
    "cmg.h_wheel" = [1.15, 1.15, 1.15, 1.15]   # vector form, or "cmg.h_wheel[1]" = 1.15

    [inputs]                          # values for inputs left unconnected (all but the optional ones,
                                      # which keep their start values: orchestrator.fmi.recorded_optional_inputs)
    "steering.torque_cmd" = [1.0, 0.0, 0.0]    # constant
    "cmg.failed" = false                       # a scalar constant: every element
    [inputs."steering.torque_cmd"]             # or tabulated: piecewise constant ("previous", default) or linear
    time = [0.0, 0.83]
    values = [[0.7071, 0.7071, 0.0], [-0.7071, 0.7071, 0.0]]

    [output]                          # what result.csv holds (optional; default: everything, every step)
    interval = 0.1                    # s between rows: a whole multiple of the step (default: the step);
                                      # the rows at start_time and stop_time are always written
    variables = ["spacecraft.*", "cmg.gimbal_angle"]   # glob patterns over instance.variable; a vector
                                      # by its base name; default ["*"].  Under Gauss-Seidel an input's
                                      # applied:<instance.input> columns come with it

The output choice thins result.csv only: the summary, the scores and the figures are computed from
every variable at every step, whatever it is (orchestrator.recorder).  The command line's
--output-interval and --variables override [output].

Every mistake found here raises :class:`ScenarioError` with the file and line.
"""
from __future__ import annotations

import functools
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import UserError, did_you_mean

MASTERS = ("gauss-seidel", "jacobi")
#: the [output] variables of a scenario that does not choose: every input and output
ALL_VARIABLES = ("*",)
OUTPUT_KEYS = ("interval", "variables")
ELEMENT = re.compile(r"^([A-Za-z_]\w*)\.([A-Za-z_]\w*)(\[[0-9, ]+\])?$")


class ScenarioError(UserError):
    """A mistake in a scenario, reported with its file and line."""


@dataclass
class InputSignal:
    """Values for one unconnected scalar input: piecewise constant or linear in time."""

    time: np.ndarray
    values: np.ndarray
    interpolation: str = "previous"

    def at(self, t: float) -> float:
        """The value at time t, in plain floats: the master's setters and the recorder call it every step,
        where the array form (at_times) costs several times as much."""
        if self.time.size == 1:
            return float(self.values[0])
        if self.interpolation == "linear":
            return float(np.interp(t, self.time, self.values))
        i = int(np.searchsorted(self.time, t + 1e-12 * max(1.0, abs(t)), side="right")) - 1
        return float(self.values[max(i, 0)])

    def at_times(self, t: np.ndarray) -> np.ndarray:
        """:meth:`at` of every time in an array, in one call, by the same operations (the same numbers;
        tests/orchestrator/test_orchestrator.py compares them)."""
        t = np.asarray(t, dtype=float)
        if self.time.size == 1:
            return np.full(t.shape, float(self.values[0]))
        if self.interpolation == "linear":
            return np.interp(t, self.time, self.values)
        i = np.searchsorted(self.time, t + 1e-12 * np.maximum(1.0, np.abs(t)), side="right") - 1
        return np.asarray(self.values, dtype=float)[np.maximum(i, 0)]


#: the parameters that describe the CMG array's geometry, which the array and every model of it (the
#: steering law's) must agree on: a scenario's [array] table (and --set array.x) gives each one to every
#: instance that has them all
ARRAY_PARAMETERS = ("h_wheel", "skew_angle")
ARRAY = "array"
#: the [array] key that picks the geometry (cmgphysics.kinematics.GEOMETRIES) of the built-in models
GEOMETRY = "geometry"
#: the [array] key that gives the wheels' total momentum, N.m.s, shared equally (h_wheel = total / n for
#: any n: arrays of equal total momentum from one scenario), instead of h_wheel
TOTAL_MOMENTUM = "total_momentum"


@dataclass
class Scenario:
    path: Path
    text: str
    description: str
    fmus: dict[str, str]                    #: instance -> model name or .fmu path
    parameters: dict[str, object]           #: "instance.var" or "instance.var[i]" -> value (scalar or list)
    connections: list[tuple[str, str, str]]  #: (source, destination, the connection as written)
    inputs: dict[str, object]               #: "instance.var" -> constant, list, or table dict
    start_time: float
    stop_time: float
    step: float
    master: str
    #: [output] interval: seconds between the rows of result.csv (None: every step)
    output_interval: float | None = None
    #: [output] variables: glob patterns over instance.variable of the columns of result.csv
    variables: list[str] = field(default_factory=lambda: list(ALL_VARIABLES))
    #: [array]: parameter -> value for every instance that models the CMG array (ARRAY_PARAMETERS)
    array: dict[str, object] = field(default_factory=dict)
    #: [array] geometry: the key of cmgphysics.kinematics.GEOMETRIES the built-in models of the array are
    #: built for (None: their default, the 4-CMG pyramid)
    geometry: str | None = None
    #: experiment fields given on the command line instead of the file: {field: its option, "--step"}
    given: dict[str, str] = field(default_factory=dict)

    def error(self, message: str, needle: str | None = None) -> ScenarioError:
        return located(ScenarioError, self.path, self.text, message, needle)


def _code(line: str) -> str:
    """A TOML line without its comment (a # outside quotes starts one)."""
    quote = None
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "\"'":
            quote = ch
        elif ch == "#":
            return line[:i]
    return line


def line_of(text: str, needle: str) -> int | None:
    """1-based line of needle in a TOML text: the line whose key it is, else the first line that has
    it outside a comment; None if there is none."""
    lines = [_code(line) for line in text.splitlines()]
    key = re.compile(r'^\s*["\']?' + re.escape(needle) + r'["\']?\s*=')
    for pick in (lambda code: key.match(code), lambda code: needle in code):
        for i, code in enumerate(lines, start=1):
            if pick(code):
                return i
    return None


def located(error_cls: type[Exception], path: Path, text: str, message: str, needle: str | None = None):
    """error_cls("path:line: message"), the line found by :func:`line_of` (just the path without one)."""
    line = line_of(text, needle) if needle else None
    return error_cls(f"{path}:{line}: {message}" if line else f"{path}: {message}")


def _number(value, what: str, scen: Scenario) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise scen.error(f"{what} must be a number, got {value!r}", what.split()[0])
    if not math.isfinite(value):
        raise scen.error(f"{what} = {value!r} must be finite", what.split()[0])
    return float(value)


def read_toml(path: Path, error_cls: type[Exception], kind: str) -> tuple[str, dict]:
    """The text of the TOML file at path and what it parses to.

    Raises error_cls("<path>: no such <kind> file") or error_cls("<path>: not valid TOML: <where and
    why>", tomllib's message naming the line and column).  Scenarios and sweep files both read this way.
    """
    if path.is_dir():
        files = sorted(f.name for f in path.glob("*.toml"))
        raise error_cls(f"{path} is a folder; give one {kind} file" + (
            f" in it, e.g. {path / files[0]} ({len(files)} there: {', '.join(files)})" if files else ""))
    if not path.is_file():
        raise error_cls(f"{path}: no such {kind} file")
    text = path.read_text(encoding="utf-8")
    try:
        return text, _fresh(_parsed(text))
    except tomllib.TOMLDecodeError as exc:
        raise error_cls(f"{path}: not valid TOML: {exc}") from None


@functools.lru_cache(maxsize=64)
def _parsed(text: str) -> dict:
    """tomllib's parse of a text, once per text (a sweep's worker reads its scenario at every run)."""
    return tomllib.loads(text)


def _fresh(data):
    """A copy of parsed TOML that shares no table or array with it (the values in them are immutable)."""
    if isinstance(data, dict):
        return {k: _fresh(v) for k, v in data.items()}
    if isinstance(data, list):
        return [_fresh(v) for v in data]
    return data


#: the keys of a scenario's [experiment] table
EXPERIMENT_KEYS = ("start_time", "stop_time", "step", "master")


def load_scenario(path: str | Path) -> Scenario:
    """Read and check the structure of a scenario file (names are checked against the FMUs later)."""
    path = Path(path)
    text, data = read_toml(path, ScenarioError, "scenario")
    scen = Scenario(path, text, "", {}, {}, [], {}, 0.0, 0.0, 0.0, "gauss-seidel")
    known = {"description", "connections", "experiment", "fmus", "parameters", "inputs", "array", "output"}
    for key in data:
        if key == "record":
            raise scen.error("record is not a scenario key; choose the columns of result.csv with [output] "
                             "variables = [...]", key)
        if key not in known:
            raise scen.error(f"unknown key {key!r}{did_you_mean(key, known)}; expected one of "
                             f"{', '.join(sorted(known))}", key)
    scen.description = str(data.get("description", ""))

    exp = data.get("experiment")
    if not isinstance(exp, dict):
        raise scen.error("missing [experiment] table (start_time, stop_time, step, master)")
    for key in exp:
        if key not in EXPERIMENT_KEYS:
            raise scen.error(f"unknown key {key!r} in [experiment]{did_you_mean(key, EXPERIMENT_KEYS)}; expected "
                             f"one of {', '.join(EXPERIMENT_KEYS)}", key)
    scen.start_time = _number(exp.get("start_time", 0.0), "start_time", scen)
    if "stop_time" not in exp:
        raise scen.error("[experiment] needs stop_time", "[experiment]")
    scen.stop_time = _number(exp["stop_time"], "stop_time", scen)
    scen.step = _number(exp.get("step", 0.01), "step", scen)
    scen.master = str(exp.get("master", "gauss-seidel"))
    check_experiment(scen)

    fmus = data.get("fmus")
    if not isinstance(fmus, dict) or not fmus:
        raise scen.error("missing [fmus] table (instance = model name or .fmu path)")
    for inst, model in fmus.items():
        if not re.match(r"^[A-Za-z_]\w*$", inst):
            raise scen.error(f"instance name {inst!r} must be an identifier", inst)
        if not isinstance(model, str):
            raise scen.error(f"[fmus] {inst} must be a model name or an .fmu path, got {model!r}", inst)
    scen.fmus = dict(fmus)

    params = data.get("parameters", {})
    if not isinstance(params, dict):
        raise scen.error("[parameters] must be a table", "parameters")
    scen.parameters = dict(params)

    array = data.get("array", {})
    if not isinstance(array, dict):
        raise scen.error("[array] must be a table (geometry, h_wheel, skew_angle)", "array")
    for key in array:
        if key not in (GEOMETRY, *ARRAY_PARAMETERS, TOTAL_MOMENTUM):
            raise scen.error(f"unknown key {key!r} in [array]; expected one of {GEOMETRY}, "
                             f"{', '.join(ARRAY_PARAMETERS)}, {TOTAL_MOMENTUM}", key)
    if TOTAL_MOMENTUM in array and ARRAY_PARAMETERS[0] in array:
        raise scen.error(f"[array] gives {ARRAY_PARAMETERS[0]} and {TOTAL_MOMENTUM}; give one or the other",
                         TOTAL_MOMENTUM)
    if GEOMETRY in array:
        from cmgphysics.kinematics import GEOMETRIES
        array = dict(array)
        scen.geometry = array.pop(GEOMETRY)
        if scen.geometry not in GEOMETRIES:
            raise scen.error(f"[array] geometry = {scen.geometry!r} is no array; choose one of "
                             f"{', '.join(GEOMETRIES)} (cmgphysics.kinematics.GEOMETRIES)", GEOMETRY)
    if array and ARRAY in scen.fmus:
        raise scen.error(f"an instance is called {ARRAY!r}, which [array] and --set {ARRAY}.x address; "
                         f"rename it", ARRAY)
    scen.array = dict(array)

    conns = data.get("connections", [])
    if not isinstance(conns, list):
        raise scen.error("connections must be a list of \"source -> destination\" strings", "connections")
    for c in conns:
        if not isinstance(c, str) or c.count("->") != 1:
            raise scen.error(f"connection {c!r} must read \"instance.output -> instance.input\"", str(c))
        src, dst = (x.strip() for x in c.split("->"))
        for end in (src, dst):
            if not ELEMENT.match(end):
                raise scen.error(f"{end!r} in connection {c!r} is not of the form instance.variable", c)
        scen.connections.append((src, dst, c))

    inputs = data.get("inputs", {})
    if not isinstance(inputs, dict):
        raise scen.error("[inputs] must be a table", "inputs")
    scen.inputs = dict(inputs)

    output = data.get("output", {})
    if not isinstance(output, dict):
        raise scen.error("[output] must be a table (interval, variables)", "output")
    for key in output:
        if key not in OUTPUT_KEYS:
            raise scen.error(f"unknown key {key!r} in [output]; expected {' or '.join(OUTPUT_KEYS)}", key)
    if "interval" in output:
        scen.output_interval = _number(output["interval"], "interval", scen)
    if "variables" in output:
        scen.variables = output["variables"]
    check_variables(scen)
    check_output_interval(scen)
    return scen


def prepare_scenario(path, step=None, master=None, stop_time=None, inputs: dict | None = None,
                     output_interval=None, variables=None, fmus: dict[str, str] | None = None) -> Scenario:
    """The scenario file with the experiment fields given on the command line (or by a sweep file)
    on top: ``step``, ``master``, ``stop_time``, ``output_interval`` and ``variables`` (None keeps the
    file's; Scenario.given records the option, to blame it) and ``inputs``, {instance.input: value or
    table} replacing or adding [inputs] entries (a later entry wins over an earlier one of the same
    elements).  ``fmus``: {instance: absolute .fmu path} replacing [fmus] entries (a sweep's run on a
    worker, with the FMUs it was sent).  The experiment is checked by CoSimulation (check_experiment),
    not here.
    """
    scen = load_scenario(path)
    for inst, fmu in (fmus or {}).items():
        if inst not in scen.fmus:
            raise scen.error(f"no instance {inst!r} to give the FMU {fmu}")
        scen.fmus[inst] = str(fmu)
    for key, option, value in (("step", "--step", step), ("master", "--master", master),
                               ("stop_time", "--stop", stop_time),
                               ("output_interval", "--output-interval", output_interval),
                               ("variables", "--variables", variables)):
        if value is not None:
            setattr(scen, key, value if key in ("master", "variables") else float(value))
            scen.given[key] = option
    check_variables(scen)
    for key, value in (inputs or {}).items():
        scen.inputs.pop(key, None)          # at the end: after the file's element entries of the same input
        scen.inputs[key] = value
    return scen


def check_variables(scen: Scenario):
    """[output] variables (or --variables) is a non-empty list of patterns; what they match is the
    recorder's to check, against the FMUs' variables."""
    v = scen.variables
    if not isinstance(v, list) or not v or not all(isinstance(x, str) and x.strip() for x in v):
        if "variables" in scen.given:
            raise ScenarioError(f"--variables {v!r}: give one or more patterns such as 'spacecraft.*'")
        raise scen.error("[output] variables must be a non-empty list of patterns over instance.variable, "
                         "such as [\"spacecraft.*\", \"cmg.gimbal_angle\"]", "variables")


def rows_every(scen: Scenario) -> int:
    """How many communication steps from one row of result.csv to the next ([output] interval / step)."""
    if scen.output_interval is None:
        return 1
    return max(1, round(scen.output_interval / scen.step))


def check_output_interval(scen: Scenario):
    """The output interval is positive and a whole multiple of the communication step; the message names
    both values and where each was given."""
    h = scen.output_interval
    if h is None:
        return
    where = f"{scen.given['output_interval']} {h!r}" if "output_interval" in scen.given else \
        f"[output] interval = {h!r}"
    step = f"{scen.given['step']} {scen.step!r}" if "step" in scen.given else f"step = {scen.step!r}"

    def fail(why):
        text = f"{where} {why}"
        if "output_interval" not in scen.given:
            return scen.error(text, "interval")
        return ScenarioError(text) if "step" in scen.given else scen.error(text, "step")
    if not (math.isfinite(h) and h > 0):
        raise fail("must be a positive number of seconds")
    n = h / scen.step
    if n < 1 - 1e-9 or abs(n - round(n)) > 1e-9 * max(1.0, n):
        raise fail(f"is not a whole multiple of the communication step, {step}"
                   + ("" if "step" in scen.given else " in [experiment]") + f" ({n:.6g} steps)")


#: at most this many communication steps in one run: every row of the result is kept in memory
MAX_STEPS = 2_000_000
#: the longest communication step, s: the steering law commands the gimbal rates once a step (the
#: shipped scenarios step at 5-10 ms)
MAX_STEP = 1.0


def check_experiment(scen: Scenario):
    """Step, start and stop time and master make sense (also after command-line overrides).

    The run must be a whole number of steps (a last, shorter step would not be the step asked for),
    at least one and at most MAX_STEPS.  A value set on the command line (Scenario.given) is blamed
    on its option, one from the file on its line.
    """
    def fail(key, why):
        value = getattr(scen, key)
        if key in scen.given:
            return ScenarioError(f"{scen.given[key]} {value!r} {why}")
        return scen.error(f"{key} = {value!r} {why}", key)

    for key in ("step", "stop_time"):
        if not math.isfinite(getattr(scen, key)):
            raise fail(key, "must be finite")
    if not (scen.step > 0):
        raise fail("step", "must be positive")
    if not (scen.stop_time > scen.start_time):
        raise fail("stop_time", f"must be after start_time = {scen.start_time!r}")
    if scen.master not in MASTERS:
        raise fail("master", f"is not a master; choose {' or '.join(MASTERS)}")
    why = steps_problem(scen.start_time, scen.stop_time, scen.step)
    if why:     # blamed on what the command line changed, else on the file's step
        raise fail("step" if "step" in scen.given or "stop_time" not in scen.given else "stop_time", why)
    if scen.step > MAX_STEP:
        raise fail("step", f"s is longer than a steering law's step can be (at most {MAX_STEP:g} s): the step is "
                           f"in seconds, 10 ms is 0.01")
    check_output_interval(scen)


def steps_problem(start: float, stop: float, step: float) -> str | None:
    """Why a positive step does not make a run from start to stop of 1 to MAX_STEPS whole steps
    (None if it does), to follow the value at fault in a message."""
    span = f"the run from {start:g} to {stop:g} s"
    steps = (stop - start) / step
    if steps < 1 - 1e-9:
        return f"is longer than {span}"
    if steps > MAX_STEPS:
        return f"makes {span} {steps:.3g} steps; at most {MAX_STEPS} (every row of the result is kept in memory)"
    if abs(steps - round(steps)) > 1e-9:
        return f"does not divide {span} ({steps:.6g} steps); choose a step that does"
    return None


def parse_set(text: str) -> tuple[str, object]:
    """'instance.var=value', 'instance.var=1,2,3' or 'instance.var=name' (a parameter that takes names,
    such as steering.law=dsea; any text that is no number is a name) from the command line."""
    if "=" not in text:
        raise ScenarioError(f"--set {text!r}: expected instance.variable=value")
    name, value = (x.strip() for x in text.split("=", 1))
    if not ELEMENT.match(name):
        raise ScenarioError(f"--set {text!r}: {name!r} is not of the form instance.variable")
    try:
        parts = [float(x) for x in value.split(",")]
    except ValueError:      # a name, e.g. steering.law=dsea: the wiring resolves it, or says what it takes
        if not value.strip("'\" "):
            raise ScenarioError(f"--set {text!r}: no value after =") from None
        return name, value.strip("'\"")
    parts = [int(x) if x.is_integer() and "." not in value and "e" not in value.lower() else x for x in parts]
    return name, parts[0] if len(parts) == 1 else parts


def input_signal(scen: Scenario, key: str, value, n: int, origin: str | None = None) -> list[InputSignal]:
    """The per-element signals of scenario input ``key`` (an input with n elements).

    ``origin``: where the value was given when not in the file (such as "--set steering.torque_cmd"),
    to blame it instead of the file's line.
    """
    def error(message):
        if origin:
            return ScenarioError(f"{origin}: {message.removeprefix(f'input {key}: ')}")
        return scen.error(message, key)
    if isinstance(value, dict):
        unknown = set(value) - {"time", "values", "interpolation"}
        if unknown:
            raise error(f"input {key}: unknown key(s) {sorted(unknown)} (time, values, interpolation)")
        if "time" not in value or "values" not in value:
            raise error(f"input {key}: a table needs 'time' and 'values'")
        times, rows = value["time"], value["values"]
        interp = value.get("interpolation", "previous")
        if interp not in ("previous", "linear"):
            raise error(f"input {key}: interpolation {interp!r}; choose previous or linear")
    else:          # a constant; a scalar for a vector input gives every element that value
        times, rows, interp = [scen.start_time], [[value] * n if n > 1 and not isinstance(value, list) else value], \
            "previous"
    try:
        t = np.asarray(times, dtype=float)
        V = np.asarray(rows, dtype=float)
    except (TypeError, ValueError):
        raise error(f"input {key}: times and values must be numbers") from None
    if t.ndim != 1 or t.size == 0 or np.any(np.diff(t) < 0):
        raise error(f"input {key}: time must be a non-empty increasing list")
    if n == 1 and V.ndim == 1:
        V = V[:, None]
    if not isinstance(value, dict) and V.size != n:
        raise error(f"input {key}: {n} value(s) needed, got {V.size}")
    if V.shape != (t.size, n):
        raise error(f"input {key}: expected {t.size} row(s) of {n} value(s), got shape {V.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(V))):
        raise error(f"input {key}: times and values must be finite")
    return [InputSignal(t, V[:, i], interp) for i in range(n)]
