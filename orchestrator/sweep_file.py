"""The sweep file: its schema, read and checked against the base scenario's FMUs.

The format is described for users in docs/sweeps.md (and in :mod:`orchestrator.sweep`'s docstring);
the runs the file defines, ``runs`` draws x the grid points, are :mod:`orchestrator.run_list`'s.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path

from .columns import LEADING_COLUMNS, OUTCOME_COLUMNS, SLEW_COLUMNS, switch_draw_names, switch_score_names
from .errors import UserError, did_you_mean

DISTRIBUTIONS = {
    "uniform": ("low", "high"),
    "normal": ("mean", "std"),
    "unit_sphere": (),
    "random_attitude": (),
    "choice": ("values",),
    "zero_momentum": (),
    "switching_unit_sphere": ("segments",),
}
#: the keys a distribution may be given besides those it needs
OPTIONAL = {"switching_unit_sphere": ("duration", "min_segment")}
#: a piecewise-constant unit request (run_list: the draw): its [vary] distribution name
SWITCHING = "switching_unit_sphere"
#: min_segment's default, s: the shortest segment a switching request is drawn with, long enough to
#: score (its error time and the reach at its end; cmgphysics.scoring.switching_score)
SWITCHING_MIN_SEGMENT = 0.5
TOP_KEYS = ("description", "scenario", "runs", "seed", "experiment", "parameters", "inputs", "vary", "slews")
SLEW_KEYS = ("angle_deg", "momentum_ratio")
#: the Spacecraft parameters [slews] sets
SLEW_SETS = ("q0", "I", "k", "K")
EXPERIMENT_KEYS = ("stop_time", "step", "master")


class SweepError(UserError):
    """A mistake in a sweep file or in what was asked of a sweep, with the file and key."""


@dataclass
class Variable:
    key: str                   #: instance.variable as written
    how: str                   #: "grid" or a distribution name
    spec: dict                 #: the table as written
    names: list[str] = field(default_factory=list)   #: scalar columns, instance.element
    target: str = ""           #: "parameter" or "input"
    integer: bool = False
    boolean: bool = False
    text: bool = False         #: the values are names (array.geometry)

    @property
    def n(self) -> int:
        return len(self.names)

    def typed(self, vals) -> list:
        """vals as the variable's type (bool, int or float)."""
        if self.text:                 # one name (a grid point) or a list of them
            return [vals] if isinstance(vals, str) else [str(x) for x in vals]
        return [bool(x) for x in vals] if self.boolean else [int(x) for x in vals] if self.integer else \
            [float(x) for x in vals]


@dataclass
class Sweep:
    path: Path
    text: str
    description: str
    scenario: Path
    runs: int
    seed: int
    experiment: dict
    parameters: dict
    inputs: dict
    vary: list[Variable]
    law_key: str = ""          #: instance.law of the steering law
    base_law: int | None = None
    slews: dict | None = None  #: [slews] as written, checked, with the base spacecraft and geometry
    slew_draws: dict | None = field(default=None, repr=False)   #: the designed slews, once made (run_list)

    def error(self, message: str, needle: str | None = None) -> SweepError:
        from .scenario import located
        return located(SweepError, self.path, self.text, message, needle)

    @property
    def grid(self) -> list[Variable]:
        return [v for v in self.vary if v.how == "grid"]

    @property
    def random(self) -> list[Variable]:
        return [v for v in self.vary if v.how != "grid"]

    @property
    def grid_points(self) -> list[tuple]:
        return list(itertools.product(*[v.spec["grid"] for v in self.grid]))

    @property
    def switching(self) -> Variable | None:
        """The switching_unit_sphere variable (at most one), or None."""
        return next((v for v in self.vary if v.how == SWITCHING), None)

    @property
    def total(self) -> int:
        return len(self.grid_points) * self.runs

    @property
    def columns(self) -> list[str]:
        """runs.csv's columns (orchestrator.columns): a varied law is not repeated after `law`."""
        return (LEADING_COLUMNS + [n for v in self.vary for n in v.names if n != self.law_key]
                + (list(SLEW_COLUMNS) if self.slews else []) + OUTCOME_COLUMNS
                + (switch_score_names(self.switching.spec["max_segments"]) if self.switching else []))

    @property
    def count_text(self) -> str:
        return count_text(self.runs, len(self.grid_points))


def count_text(runs: int, grid_points: int) -> str:
    """The number of runs of a sweep as it comes about: '3000 runs (runs = 500 draws x 6 grid points)'."""
    def n(k, what):
        return f"{k} {what}{'s' if k != 1 else ''}"
    return f"{n(runs * grid_points, 'run')} (runs = {n(runs, 'draw')} x {n(grid_points, 'grid point')})"


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def read_sweep(path, fmu_dir="build/fmus", rebuild: bool = True) -> Sweep:
    """Read and check a sweep file; every name is checked against the base scenario's FMUs
    (run_list.load_sweep also puts the first draw of every grid point through the master's checks).

    ``rebuild``: False checks against the FMUs in fmu_dir as they are (a sweep's snapshot).
    Raises SweepError (file:line: message) before anything runs.
    """
    from .wiring import Wiring, builtin_models, named_value
    from .build import ensure_fmus
    from .scenario import MASTERS, ScenarioError, load_scenario, read_toml

    path = Path(path)
    text, data = read_toml(path, SweepError, "sweep")
    sw = Sweep(path, text, "", Path(), 1, 0, {}, {}, {}, [])
    for key in data:
        if key not in TOP_KEYS:
            raise sw.error(f"unknown key {key!r}{did_you_mean(key, TOP_KEYS)}; expected one of {', '.join(TOP_KEYS)}", key)
    sw.description = str(data.get("description", ""))

    if "scenario" not in data or not isinstance(data["scenario"], str):
        raise sw.error('scenario = "path/to/scenario.toml" (relative to the sweep file) is missing')
    scen_path = Path(data["scenario"])
    sw.scenario = (scen_path if scen_path.is_absolute() else path.parent / scen_path).resolve()
    if not sw.scenario.is_file():
        raise sw.error(f"scenario {data['scenario']!r}: no such file ({sw.scenario})", "scenario")

    for key, low in (("runs", 1), ("seed", 0)):
        if key in data:
            v = data[key]
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise sw.error(f"{key} = {v!r} must be an integer >= {low}", key)
            setattr(sw, key, v)

    exp = data.get("experiment", {})
    if not isinstance(exp, dict):
        raise sw.error("[experiment] must be a table (stop_time, step, master)", "experiment")
    for key, v in exp.items():
        if key not in EXPERIMENT_KEYS:
            raise sw.error(f"unknown key {key!r} in [experiment]{did_you_mean(key, EXPERIMENT_KEYS)}; expected "
                           f"{', '.join(EXPERIMENT_KEYS)}", key)
        if key == "master":
            if v not in MASTERS:
                raise sw.error(f"master = {v!r}; choose {' or '.join(MASTERS)}", key)
        elif not _is_number(v) or v <= 0:
            raise sw.error(f"{key} = {v!r} must be a positive number", key)
    sw.experiment = dict(exp)

    for table in ("parameters", "inputs"):
        value = data.get(table, {})
        if not isinstance(value, dict):
            raise sw.error(f"[{table}] must be a table", table)
        setattr(sw, table, dict(value))

    vary = data.get("vary", {})
    if not isinstance(vary, dict):
        raise sw.error("[vary] must be a table of instance.variable = {grid = [...]} or {distribution = ...}",
                       "vary")
    for key, spec in vary.items():
        sw.vary.append(_parse_variable(sw, key, spec))
    if sw.runs > 1 and not sw.random and "slews" not in data:
        raise sw.error(f"runs = {sw.runs} but nothing in [vary] is random (grids only need runs = 1)", "runs")

    # ---- names against the scenario and its FMUs
    try:
        scen = load_scenario(sw.scenario)
    except ScenarioError as exc:
        raise sw.error(f"base scenario: {exc}", "scenario") from None
    arrays = _array_grid(sw, scen)
    if arrays and ("slews" in data or any(v.how == "zero_momentum" for v in sw.vary)):
        raise sw.error(f"[vary] {ARRAY_KEY!r}: [slews] and zero_momentum are designed for one array; they "
                       f"cannot go with a grid of arrays", ARRAY_KEY)
    try:
        models = [m for key in arrays or [None] for m in
                  builtin_models(scen, [] if key is None else [(ARRAY_KEY, key)])]
        fmu_dir = ensure_fmus(Path(fmu_dir), models) if rebuild else Path(fmu_dir)
        sim = Wiring(scen, fmu_dir)
    except ScenarioError as exc:
        raise sw.error(f"base scenario: {exc}", "scenario") from None
    from .reference import base_model
    models = {i: base_model(m) for i, m in sim.models.items()}
    steering = [i for i, m in models.items() if m == "SteeringLaw"]
    if not steering or "CmgArray" not in models.values():
        raise sw.error(f"the base scenario {sw.scenario.name} needs a CmgArray and a SteeringLaw instance "
                       f"(it has {', '.join(f'{i} = {m}' for i, m in models.items())})", "scenario")
    for v in sw.vary:
        _resolve_variable(sw, sim, v)
    if "slews" in data:
        _parse_slews(sw, sim, data["slews"])
    for key, value in sw.parameters.items():      # a law by name: its code (the runs' law column)
        sw.parameters[key] = _named(sw, sim, key, value, f"[parameters] {key!r}")
    sw.law_key = f"{steering[0]}.law"
    law_var = sim.instances[steering[0]].variables["law"]
    sw.base_law = int(sw.parameters.get(sw.law_key, named_value(
        "SteeringLaw", "law", scen.parameters.get(sw.law_key, law_var.start))))   # the scenario's: wired above

    return sw


#: the [vary] key that varies the array (its grid: keys of cmgphysics.kinematics.GEOMETRIES), as
#: --set array.geometry=KEY picks it for a run (orchestrator.wiring.scenario_models)
ARRAY_KEY = "array.geometry"


def _array_grid(sw: Sweep, scen) -> list[str]:
    """The arrays a [vary] "array.geometry" grid names, checked (the sweep's FMUs are built for each); []
    without one.  Each run then uses its array's CmgArray and SteeringLaw: the base scenario must fit
    every array (e.g. [array] total_momentum, inputs given as scalars for every gimbal)."""
    from cmgphysics.kinematics import GEOMETRIES
    v = next((v for v in sw.vary if v.key == ARRAY_KEY), None)
    if v is None:
        return []
    if v.how != "grid":
        raise sw.error(f"[vary] {ARRAY_KEY!r}: the array varies by a grid of names, e.g. grid = [\"pyramid4\", "
                       f"\"roof6\"]", ARRAY_KEY)
    for key in v.spec["grid"]:
        if key not in GEOMETRIES:
            raise sw.error(f"[vary] {ARRAY_KEY!r}: {key!r} is no array; choose from {', '.join(GEOMETRIES)}",
                           ARRAY_KEY)
    if "array" in scen.fmus:
        raise sw.error(f"[vary] {ARRAY_KEY!r}: the base scenario has an instance called 'array'", ARRAY_KEY)
    v.target, v.text, v.names = "parameter", True, [ARRAY_KEY]
    return list(v.spec["grid"])


def _parse_variable(sw: Sweep, key: str, spec) -> Variable:
    from .scenario import ELEMENT
    where = f"[vary] {key!r}"
    if not ELEMENT.match(key):
        raise sw.error(f"{where}: not of the form instance.variable", key)
    if not isinstance(spec, dict):
        raise sw.error(f"{where}: expected {{grid = [...]}} or {{distribution = \"...\", ...}}, got {spec!r}", key)
    if ("grid" in spec) == ("distribution" in spec):
        raise sw.error(f"{where}: give exactly one of grid or distribution", key)
    if "grid" in spec:
        if set(spec) != {"grid"}:
            raise sw.error(f"{where}: a grid takes no other keys, got {sorted(set(spec) - {'grid'})}", key)
        if not isinstance(spec["grid"], list) or not spec["grid"]:
            raise sw.error(f"{where}: grid must be a non-empty list of values", key)
        return Variable(key, "grid", spec)
    dist = spec["distribution"]
    if dist not in DISTRIBUTIONS:
        raise sw.error(f"{where}: unknown distribution {dist!r}; choose one of {', '.join(DISTRIBUTIONS)}", key)
    needed = DISTRIBUTIONS[dist]
    optional = OPTIONAL.get(dist, ())
    extra = set(spec) - {"distribution", *needed, *optional}
    if extra:
        raise sw.error(f"{where}: unknown key(s) {sorted(extra)} for {dist} "
                       f"({', '.join((*needed, *optional)) if needed or optional else 'it takes none'})", key)
    missing = [k for k in needed if k not in spec]
    if missing:
        raise sw.error(f"{where}: {dist} needs {', '.join(missing)}", key)
    if dist == "choice" and (not isinstance(spec["values"], list) or not spec["values"]):
        raise sw.error(f"{where}: values must be a non-empty list", key)
    if dist == SWITCHING:
        if any(v.how == SWITCHING for v in sw.vary):
            raise sw.error(f"{where}: a sweep has at most one {SWITCHING} variable", key)
        seg = spec["segments"]
        if not (isinstance(seg, list) and seg and all(isinstance(x, int) and not isinstance(x, bool) and x >= 1
                                                      for x in seg)):
            raise sw.error(f"{where}: segments = {seg!r} must be a non-empty list of integers >= 1 (the numbers "
                           f"of segments to draw from, e.g. [2, 3])", key)
        for k in OPTIONAL[SWITCHING]:
            if k in spec and (not _is_number(spec[k]) or spec[k] <= 0):
                raise sw.error(f"{where}: {k} = {spec[k]!r} must be a positive number of seconds", key)
    return Variable(key, dist, spec)


def _vector(sw: Sweep, v: Variable, value, what: str) -> list:
    """value as a list of v.n numbers (a scalar broadcast only where the caller allows it)."""
    import numpy as np
    vals = value if isinstance(value, list) else [value]
    vals = list(np.ravel(np.asarray(vals, dtype=object))) if any(isinstance(x, list) for x in vals) else vals
    if len(vals) != v.n:
        raise sw.error(f"[vary] {v.key!r}: {what} {value!r} has {len(vals)} value(s); {v.key} has {v.n} "
                       f"element(s)", v.key)
    for x in vals:
        if v.boolean:
            if not isinstance(x, bool):
                raise sw.error(f"[vary] {v.key!r}: {what} {value!r}: {v.key} is a Boolean, got {x!r}", v.key)
            continue
        if not _is_number(x):
            raise sw.error(f"[vary] {v.key!r}: {what} {value!r}: {x!r} is not a finite number", v.key)
        if v.integer and float(x) != int(x):
            raise sw.error(f"[vary] {v.key!r}: {what} {value!r}: {v.key} is an Integer, got {x!r}", v.key)
    return v.typed(vals)


def _named(sw: Sweep, sim, key: str, value, where: str):
    """value of sweep entry ``key`` (instance.variable) with a name for a parameter that takes names (a
    steering law) turned into its code by the one resolution, orchestrator.wiring.named_value; a
    vector's elements one by one."""
    from .scenario import ELEMENT
    from .wiring import named_value
    m = ELEMENT.match(key)
    inst = sim.instances.get(m.group(1)) if m else None
    if inst is None:
        return value
    names = inst.expand(m.group(2) + (m.group(3) or "").replace(" ", ""))
    try:
        if isinstance(value, list) and len(value) == len(names):
            return [named_value(inst.md.modelName, n, x) for n, x in zip(names, value)]
        return named_value(inst.md.modelName, names[0], value) if len(names) == 1 else value
    except ValueError as exc:
        raise sw.error(f"{where}: {exc}", key) from None


def _resolve_variable(sw: Sweep, sim, v: Variable):
    from .scenario import ELEMENT
    if v.key == ARRAY_KEY and v.text:        # checked by _array_grid; each run's wiring checks the rest
        return
    m = ELEMENT.match(v.key)
    inst_name, base = m.group(1), m.group(2) + (m.group(3) or "").replace(" ", "")
    if inst_name not in sim.instances:
        raise sw.error(f"[vary] {v.key!r}: unknown instance {inst_name!r} (the scenario has "
                       f"{', '.join(sim.instances)})", v.key)
    inst = sim.instances[inst_name]
    scalars = inst.expand(base)
    if not scalars:
        choices = sorted({n.split("[")[0] for n in inst.names("parameter") + inst.names("input")
                          if (inst_name, n) not in sim.links})
        raise sw.error(f"[vary] {v.key!r}: {inst_name} has no variable {base!r} (parameters and free inputs: "
                       f"{', '.join(choices)})", v.key)
    causalities = {inst.variables[n].causality for n in scalars}
    if causalities == {"parameter"}:
        v.target = "parameter"
    elif causalities == {"input"}:
        linked = [n for n in scalars if (inst_name, n) in sim.links]
        if linked:
            raise sw.error(f"[vary] {v.key!r}: {inst_name}.{linked[0]} is connected in the scenario; only "
                           f"unconnected inputs can vary", v.key)
        v.target = "input"
    else:
        raise sw.error(f"[vary] {v.key!r}: {', '.join(sorted(causalities))}; only parameters and unconnected "
                       f"inputs can vary", v.key)
    if v.key in sw.parameters or v.key in sw.inputs:
        raise sw.error(f"[vary] {v.key!r} is also fixed in [parameters] or [inputs]; give one or the other", v.key)
    types = {inst.variables[n].type for n in scalars}
    if len(types) != 1 or types - {"Real", "Integer", "Boolean"}:
        raise sw.error(f"[vary] {v.key!r}: only Real, Integer and Boolean variables can vary", v.key)
    v.integer, v.boolean = types == {"Integer"}, types == {"Boolean"}
    v.names = [f"{inst_name}.{n}" for n in scalars]

    s = v.spec
    for k in ("grid", "values"):          # a law by name: its code
        if k in s and isinstance(s[k], list):
            s[k] = [_named(sw, sim, v.key, x, f"[vary] {v.key!r}") for x in s[k]]
    if v.how == "grid":
        s["grid"] = [_vector(sw, v, x, "grid value") for x in s["grid"]]
        return
    if (v.integer or v.boolean) and v.how != "choice":
        raise sw.error(f"[vary] {v.key!r} is {'an Integer' if v.integer else 'a Boolean'}: vary it with a grid "
                       f"or distribution = \"choice\"", v.key)
    if v.how == "unit_sphere" and v.n != 3:
        raise sw.error(f"[vary] {v.key!r}: unit_sphere draws 3-vectors; {v.key} has {v.n} element(s)", v.key)
    if v.how == "random_attitude" and v.n != 4:
        raise sw.error(f"[vary] {v.key!r}: random_attitude draws unit quaternions (4 elements); {v.key} has "
                       f"{v.n}", v.key)
    if v.how == "zero_momentum":
        _zero_momentum_geometry(sw, sim, v, inst_name, base)
    if v.how == SWITCHING:
        _switching(sw, sim, v)
    if v.how in ("uniform", "normal"):
        a, b = DISTRIBUTIONS[v.how]
        for k in (a, b):
            if not isinstance(s[k], list):
                s[k] = [s[k]] * v.n          # a scalar bound applies to every element
            s[k] = _vector(sw, v, s[k], k)
        if v.how == "uniform" and any(lo >= hi for lo, hi in zip(s["low"], s["high"])):
            raise sw.error(f"[vary] {v.key!r}: low = {s['low']} must be below high = {s['high']}", v.key)
        if v.how == "normal" and any(x < 0 for x in s["std"]):
            raise sw.error(f"[vary] {v.key!r}: std = {s['std']} must be >= 0", v.key)
    if v.how == "choice":
        s["values"] = [_vector(sw, v, x, "choice value") for x in s["values"]]


def _switching(sw: Sweep, sim, v: Variable):
    """Check a switching_unit_sphere variable against the experiment; fill in its spec's defaults
    (duration: the run's length, min_segment: SWITCHING_MIN_SEGMENT), its start time and its columns."""
    from .reference import base_model
    inst_name = v.key.split(".")[0]
    where = f"[vary] {v.key!r}"
    if v.target != "input" or v.n != 3 or base_model(sim.models.get(inst_name, "")) != "SteeringLaw" \
            or v.key != f"{inst_name}.torque_cmd":
        raise sw.error(f"{where}: {SWITCHING} draws a piecewise-constant unit torque request, the input "
                       f"torque_cmd of a SteeringLaw (as \"steering.torque_cmd\")", v.key)
    s = v.spec
    start = float(sim.scen.start_time)
    length = float(sw.experiment.get("stop_time", sim.scen.stop_time)) - start
    step = float(sw.experiment.get("step", sim.scen.step))
    duration = float(s.get("duration", length))
    min_segment = float(s.get("min_segment", SWITCHING_MIN_SEGMENT))
    if duration > length * (1 + 1e-12):
        raise sw.error(f"{where}: duration = {duration:g} s is longer than the run ({length:g} s from the start "
                       f"time to the stop time): its last segments would not be run", v.key)
    if min_segment < step * (1 - 1e-12):
        raise sw.error(f"{where}: min_segment = {min_segment:g} s is shorter than the step ({step:g} s): every "
                       f"segment must hold a communication point to be scored", v.key)
    most = max(s["segments"])
    if most * min_segment > duration * (1 + 1e-12):
        raise sw.error(f"{where}: {most} segments of at least min_segment = {min_segment:g} s do not fit in "
                       f"duration = {duration:g} s (max(segments) x min_segment must be <= duration)", v.key)
    s.update(duration=duration, min_segment=min_segment, start=start, max_segments=most)
    v.names = switch_draw_names(v.key, most)


def _zero_momentum_geometry(sw: Sweep, sim, v: Variable, inst_name: str, base: str):
    """Check a zero_momentum variable; v.spec["geometry"] = the CmgArray's h_wheel and skew_angle."""
    from .reference import base_model
    if base_model(sim.models.get(inst_name, "")) != "CmgArray" or base != "gimbal_angle0":
        raise sw.error(f"[vary] {v.key!r}: zero_momentum draws the initial gimbal angles of a CmgArray "
                       f"(its gimbal_angle0)", v.key)
    varied = [o.key for o in sw.vary if o.key.split("[")[0] in (f"{inst_name}.h_wheel", f"{inst_name}.skew_angle")]
    if varied:
        raise sw.error(f"[vary] {v.key!r}: zero_momentum needs a fixed geometry, but {varied[0]} varies", v.key)
    v.spec["geometry"] = _geometry(sw, sim, inst_name)
    v.spec["model"] = sim.models[inst_name]


def _base_value(sw: Sweep, sim, inst_name: str, name: str) -> list[float]:
    """The scalars of a variable every run starts from: the sweep's [parameters], else the scenario's,
    else the FMU's start values (a whole vector or matrix given as nested lists is flattened)."""
    import numpy as np
    inst, out = sim.instances[inst_name], []
    for k, scalar in enumerate(inst.expand(name)):
        for table in (sw.parameters, sim.scen.parameters):
            if f"{inst_name}.{scalar}" in table:
                out.append(float(table[f"{inst_name}.{scalar}"]))
                break
            if f"{inst_name}.{name}" in table:
                whole = table[f"{inst_name}.{name}"]
                out.append(float(np.ravel(whole)[k] if isinstance(whole, list) else whole))
                break
        else:
            out.append(float(inst.variables[scalar].start))
    return out


def _geometry(sw: Sweep, sim, inst_name: str) -> dict:
    """A CmgArray's base geometry as parameters {instance.variable[i]: value} (what
    results.envelope_array maps to the RotorArray)."""
    out = {f"{inst_name}.h_wheel[{i}]": x for i, x in enumerate(_base_value(sw, sim, inst_name, "h_wheel"), 1)}
    if sim.instances[inst_name].expand("skew_angle"):           # a fixed table (the box) has none
        out[f"{inst_name}.skew_angle"] = _base_value(sw, sim, inst_name, "skew_angle")[0]
    return out


def _parse_slews(sw: Sweep, sim, spec):
    """Check [slews] (module docstring) and keep what designing the slews needs."""
    if not isinstance(spec, dict):
        raise sw.error("[slews] must be a table: angle_deg = [low, high], momentum_ratio = [low, high]", "slews")
    for key in spec:
        if key not in SLEW_KEYS:
            raise sw.error(f"unknown key {key!r} in [slews]; expected {', '.join(SLEW_KEYS)}", key)
    for key, top in (("angle_deg", 180.0), ("momentum_ratio", math.inf)):
        if key not in spec:
            raise sw.error(f"[slews] needs {key} = [low, high]", "slews")
        v = spec[key]
        if not (isinstance(v, list) and len(v) == 2 and all(_is_number(x) for x in v) and 0 < v[0] <= v[1] <= top):
            raise sw.error(f"[slews] {key} = {v!r} must be [low, high] with 0 < low <= high"
                           + (f" <= {top:g}" if math.isfinite(top) else ""), key)
    craft = [i for i, m in sim.models.items() if m == "Spacecraft"]
    from .reference import base_model
    cmg = [i for i, m in sim.models.items() if base_model(m) == "CmgArray"]
    if not craft:
        raise sw.error(f"[slews] needs a Spacecraft instance in the base scenario {sw.scenario.name}", "slews")
    sc, arr = craft[0], cmg[0]
    set_here = f"{sc}.{SLEW_SETS[0]}"                     # q0: neither fixed nor varied
    base = {f"{sc}.{n}" for n in (*SLEW_SETS[1:], "q_target")} | {f"{arr}.h_wheel", f"{arr}.skew_angle"}
    clashes = [(k, "[vary]") for k in (v.key for v in sw.vary) if k.split("[")[0] in base | {set_here}]
    clashes += [(k, "[parameters]") for k in sw.parameters if k.split("[")[0] == set_here]
    if clashes:
        key, what = clashes[0]
        raise sw.error(f"{what} {key!r}: [slews] sets {sc}'s q0, I, k and K from the base spacecraft and "
                       f"geometry; give that one fixed (I, k, K, q_target) or not at all (q0)", key)
    sw.slews = {"angle_deg": [float(x) for x in spec["angle_deg"]],
                "momentum_ratio": [float(x) for x in spec["momentum_ratio"]], "spacecraft": sc,
                "geometry": _geometry(sw, sim, arr), "cmg": arr, "model": sim.models[arr],
                **{n: _base_value(sw, sim, sc, n) for n in ("I", "k", "K", "q_target")},
                "step": float(sw.experiment.get("step", sim.scen.step)),
                "duration": float(sw.experiment.get("stop_time", sim.scen.stop_time)) - sim.scen.start_time}
