"""Monte Carlo sweeps: many independent co-simulations of one scenario, with what varies drawn or gridded.

A sweep file (TOML; see sweeps/*.toml) names a base scenario and what varies::

    description = "..."
    scenario = "../scenarios/sim1_constant_torque.toml"   # relative to the sweep file
    runs = 500                 # random draws (default 1); the run list is every grid point x every draw
    seed = 1                   # default 0

    [experiment]               # optional, on top of the scenario's: stop_time, step, master
    stop_time = 4.0

    [parameters]               # optional fixed parameter settings for every run
    "steering.C" = 1.25

    [inputs]                   # optional fixed values of inputs for every run (constants or tables)

    [vary]                     # instance.variable (a parameter or an unconnected input) = how it varies
    "steering.law" = {grid = [0, 1, 2, 3, 4, 5]}            # every value; a vector's values are lists
    "steering.torque_cmd" = {distribution = "unit_sphere"}  # uniform unit 3-vector
    "spacecraft.q_target" = {distribution = "random_attitude"}   # uniform unit quaternion, q[1] >= 0
    "cmg.gimbal_angle0" = {distribution = "uniform", low = -3.14, high = 3.14}  # per element
    "steering.C" = {distribution = "normal", mean = 1.0, std = 0.1}
    "steering.p" = {distribution = "choice", values = [1.0, 1.5, 2.0]}

Reproducibility.  Every random draw is made up front in the parent process: the
values of variable K in draw r are row r of ``default_rng([seed, crc32(K)]).<dist>(size=(runs, n))``,
so a run's inputs depend only on the seed, the variable and the draw index, not on
the scheduler, the number of workers, or which other variables vary.  The runs are
ordered draw by draw (all grid points of draw 0, then of draw 1, ...) and
``run_id = draw * (number of grid points) + grid index``.

Each run is one call of :func:`run_one` (a co-simulation with its own FMU
instances in a temporary folder, removed afterwards) in a worker process: a local
process pool (default: one worker per core) or, with ``scheduler``, an existing Dask
distributed cluster.  Rows are appended to ``OUT/runs.csv`` as runs finish (the order
differs between schedulers; ``run_id`` identifies a row); ``resume`` skips the
run_ids already there.  ``OUT/sweep.json`` records what the rows came from (hashes
of the sweep file, the scenario and the physics sources) and ``OUT/fmus/`` the FMUs
every run of the sweep uses.

Outcome of a run (columns of runs.csv):

* ``min_m``: minimum manipulability m = sqrt(det J J^T) over the run;
* ``t_first_singular``: first communication point with m < SINGULAR_M = 0.05 (empty if none),
  ``h_at_first_singular`` = |h| there, ``envelope_at_first_singular`` = the saturation
  envelope's extent along h there (:func:`cmgphysics.singularity.envelope_extent`);
* ``outcome``: ``internal_singularity`` if at that first singular point |h| < INTERNAL_FRACTION
  (0.98) x the envelope extent along h, ``saturation`` if |h| is at or beyond it, ``ok`` if m never
  fell below 0.05, ``failed: <message>`` if the co-simulation failed (a row, not a crash);
* ``max_h``: the largest |h| (the momentum the law used), ``max_h_frac``: the largest |h| / envelope
  extent along h (how close the array came to saturation);
* closed loop only (a Spacecraft instance): ``final_att_error`` and ``settling_time``, the first
  communication point (from the start) after which the attitude error stays within
  SETTLE_DEG = 1 deg to the end of the run (0 if it never exceeds it, empty if it has not
  settled by the end);
* ``wall_time_s`` of the run inside its worker (FMU unpacking included).
"""
from __future__ import annotations

import argparse
import csv
import hashlib
import itertools
import json
import math
import os
import shutil
import sys
import tempfile
import threading
import time
import tomllib
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# The physics core is imported here, at module level, on purpose: a worker process then holds the
# project's cmgphysics before it instantiates any FMU, so the slaves' `import cmgphysics` finds it
# in sys.modules and never depends on the per-run unpacking folder, which run_one deletes.
from cmgphysics.kinematics import pyramid
from cmgphysics.singularity import envelope_extent

from .run import SINGULAR_M

#: "internal singularity before saturation": at the first m < SINGULAR_M, |h| is below this
#: fraction of the saturation envelope's extent along h
INTERNAL_FRACTION = 0.98
#: attitude-error band of the settling time, deg
SETTLE_DEG = 1.0

DISTRIBUTIONS = {
    "uniform": ("low", "high"),
    "normal": ("mean", "std"),
    "unit_sphere": (),
    "random_attitude": (),
    "choice": ("values",),
}
TOP_KEYS = ("description", "scenario", "runs", "seed", "experiment", "parameters", "inputs", "vary")
EXPERIMENT_KEYS = ("stop_time", "step", "master")
OUTCOME_COLUMNS = ["outcome", "min_m", "t_first_singular", "h_at_first_singular", "envelope_at_first_singular",
                   "max_h", "max_h_frac", "final_att_error", "settling_time", "wall_time_s"]
#: time-dependent columns: everything of a row except these is fixed by (seed, run_id)
NONDETERMINISTIC = ("wall_time_s",)


class SweepError(ValueError):
    """A mistake in a sweep file or in what was asked of a sweep, with the file and key."""


# ---------------------------------------------------------------------------------------------- the sweep file

@dataclass
class Variable:
    key: str                   #: instance.variable as written
    how: str                   #: "grid" or a distribution name
    spec: dict                 #: the table as written
    names: list[str] = field(default_factory=list)   #: scalar columns, instance.element
    target: str = ""           #: "parameter" or "input"
    integer: bool = False

    @property
    def n(self) -> int:
        return len(self.names)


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

    def error(self, message: str, needle: str | None = None) -> SweepError:
        line = None
        if needle:
            for i, text in enumerate(self.text.splitlines(), start=1):
                if needle in text:
                    line = i
                    break
        where = f"{self.path}:{line}" if line else str(self.path)
        return SweepError(f"{where}: {message}")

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
    def total(self) -> int:
        return len(self.grid_points) * self.runs

    @property
    def columns(self) -> list[str]:
        return ["run_id", "draw", "law"] + [n for v in self.vary for n in v.names] + OUTCOME_COLUMNS


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def load_sweep(path, fmu_dir="build/fmus") -> Sweep:
    """Read and check a sweep file; every name is checked against the base scenario's FMUs.

    Raises SweepError (file:line: message) before anything runs.
    """
    from .master import CoSimulation
    from .run import ensure_fmus
    from .scenario import ScenarioError, check_experiment, load_scenario

    path = Path(path)
    if not path.is_file():
        raise SweepError(f"{path}: no such sweep file")
    text = path.read_text(encoding="utf-8")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{path}: not valid TOML: {exc}") from None
    sw = Sweep(path, text, "", Path(), 1, 0, {}, {}, {}, [])
    for key in data:
        if key not in TOP_KEYS:
            raise sw.error(f"unknown key {key!r}; expected one of {', '.join(TOP_KEYS)}", key)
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
            raise sw.error(f"unknown key {key!r} in [experiment]; expected {', '.join(EXPERIMENT_KEYS)}", key)
        if key == "master":
            if v not in ("gauss-seidel", "jacobi"):
                raise sw.error(f"master = {v!r}; choose gauss-seidel or jacobi", key)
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
    if sw.runs > 1 and not sw.random:
        raise sw.error(f"runs = {sw.runs} but nothing in [vary] is random (grids only need runs = 1)", "runs")

    # ---- names against the scenario and its FMUs
    try:
        scen = load_scenario(sw.scenario)
    except ScenarioError as exc:
        raise sw.error(f"base scenario: {exc}", "scenario") from None
    try:
        sim = CoSimulation(scen, ensure_fmus(Path(fmu_dir)))
    except ScenarioError as exc:
        raise sw.error(f"base scenario: {exc}", "scenario") from None
    models = sim.models
    steering = [i for i, m in models.items() if m == "SteeringLaw"]
    if not steering or "CmgArray" not in models.values():
        raise sw.error(f"the base scenario {sw.scenario.name} needs a CmgArray and a SteeringLaw instance "
                       f"(it has {', '.join(f'{i} = {m}' for i, m in models.items())})", "scenario")
    for v in sw.vary:
        _resolve_variable(sw, sim, v)
    sw.law_key = f"{steering[0]}.law"
    law_var = sim.instances[steering[0]].variables["law"]
    sw.base_law = int(sw.parameters.get(sw.law_key, scen.parameters.get(sw.law_key, law_var.start)))

    # ---- draw 0 of every grid point through the master's own checks (element counts, types, ...)
    draws = _draws(sw)
    for g, point in enumerate(sw.grid_points):
        spec = _spec(sw, g, point, 0, draws, fmu_dir)
        trial = load_scenario(sw.scenario)
        trial.inputs.update(spec["inputs"])
        trial.master = sw.experiment.get("master", trial.master)
        trial.step = float(sw.experiment.get("step", trial.step))
        trial.stop_time = float(sw.experiment.get("stop_time", trial.stop_time))
        try:
            check_experiment(trial)
            CoSimulation(trial, Path(fmu_dir), spec["overrides"])
        except ScenarioError as exc:
            raise sw.error(f"run {spec['run_id']} ({', '.join(f'{v.key} = {x}' for v, x in zip(sw.grid, point))}"
                           f"): {exc}") from None
    return sw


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
    extra = set(spec) - {"distribution", *needed}
    if extra:
        raise sw.error(f"{where}: unknown key(s) {sorted(extra)} for {dist} "
                       f"({', '.join(needed) if needed else 'it takes none'})", key)
    missing = [k for k in needed if k not in spec]
    if missing:
        raise sw.error(f"{where}: {dist} needs {', '.join(missing)}", key)
    if dist == "choice" and (not isinstance(spec["values"], list) or not spec["values"]):
        raise sw.error(f"{where}: values must be a non-empty list", key)
    return Variable(key, dist, spec)


def _vector(sw: Sweep, v: Variable, value, what: str) -> list:
    """value as a list of v.n numbers (a scalar broadcast only where the caller allows it)."""
    vals = value if isinstance(value, list) else [value]
    vals = list(np.ravel(np.asarray(vals, dtype=object))) if any(isinstance(x, list) for x in vals) else vals
    if len(vals) != v.n:
        raise sw.error(f"[vary] {v.key!r}: {what} {value!r} has {len(vals)} value(s); {v.key} has {v.n} "
                       f"element(s)", v.key)
    for x in vals:
        if not _is_number(x):
            raise sw.error(f"[vary] {v.key!r}: {what} {value!r}: {x!r} is not a finite number", v.key)
        if v.integer and float(x) != int(x):
            raise sw.error(f"[vary] {v.key!r}: {what} {value!r}: {v.key} is an Integer, got {x!r}", v.key)
    return [int(x) for x in vals] if v.integer else [float(x) for x in vals]


def _resolve_variable(sw: Sweep, sim, v: Variable):
    from .scenario import ELEMENT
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
    if types - {"Real", "Integer"}:
        raise sw.error(f"[vary] {v.key!r}: only Real and Integer variables can vary", v.key)
    v.integer = types == {"Integer"}
    v.names = [f"{inst_name}.{n}" for n in scalars]

    s = v.spec
    if v.how == "grid":
        s["grid"] = [_vector(sw, v, x, "grid value") for x in s["grid"]]
        return
    if v.integer and v.how != "choice":
        raise sw.error(f"[vary] {v.key!r} is an Integer: vary it with a grid or distribution = \"choice\"", v.key)
    if v.how == "unit_sphere" and v.n != 3:
        raise sw.error(f"[vary] {v.key!r}: unit_sphere draws 3-vectors; {v.key} has {v.n} element(s)", v.key)
    if v.how == "random_attitude" and v.n != 4:
        raise sw.error(f"[vary] {v.key!r}: random_attitude draws unit quaternions (4 elements); {v.key} has "
                       f"{v.n}", v.key)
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


# ---------------------------------------------------------------------------------------------- the run list

def _draws(sw: Sweep) -> dict[str, np.ndarray]:
    """{variable key: array (runs, n)} of every random variable, fixed by (seed, key, draw index)."""
    out = {}
    for v in sw.random:
        rng = np.random.default_rng([sw.seed, zlib.crc32(v.key.encode("utf-8"))])
        shape = (sw.runs, v.n)
        s = v.spec
        if v.how == "uniform":
            x = rng.uniform(s["low"], s["high"], size=shape)
        elif v.how == "normal":
            x = rng.normal(s["mean"], s["std"], size=shape)
        elif v.how in ("unit_sphere", "random_attitude"):
            x = rng.standard_normal(size=shape)
            x /= np.linalg.norm(x, axis=1, keepdims=True)
            if v.how == "random_attitude":        # q and -q are one attitude: keep q[1] >= 0
                x *= np.where(x[:, :1] < 0, -1.0, 1.0)
        else:   # choice
            x = np.array(s["values"], dtype=object)[rng.integers(len(s["values"]), size=sw.runs)]
            x = np.array([list(r) for r in x], dtype=object)
        out[v.key] = x
    return out


def _spec(sw: Sweep, g: int, point: tuple, r: int, draws: dict, fmu_dir) -> dict:
    values, overrides, inputs = {}, list(sw.parameters.items()), dict(sw.inputs)
    chosen = dict(zip((v.key for v in sw.grid), point))
    for v in sw.vary:
        vals = chosen[v.key] if v.how == "grid" else draws[v.key][r]
        vals = [int(x) if v.integer else float(x) for x in vals]
        values.update(zip(v.names, vals))
        value = vals[0] if len(vals) == 1 and "[" not in v.names[0] else vals
        if v.target == "parameter":
            overrides.append((v.key, value))
        else:
            inputs[v.key] = value
    law = next((val for k, val in overrides if k == sw.law_key), sw.base_law)
    return {"run_id": r * len(sw.grid_points) + g, "draw": r, "law": int(law), "values": values,
            "scenario": str(sw.scenario), "fmu_dir": str(fmu_dir), "overrides": overrides, "inputs": inputs,
            "step": sw.experiment.get("step"), "stop_time": sw.experiment.get("stop_time"),
            "master": sw.experiment.get("master")}


def run_specs(sw: Sweep, fmu_dir) -> list[dict]:
    """Every run of the sweep, in run_id order."""
    draws, points = _draws(sw), sw.grid_points
    specs = [_spec(sw, g, p, r, draws, Path(fmu_dir).resolve()) for r in range(sw.runs)
             for g, p in enumerate(points)]
    assert [s["run_id"] for s in specs] == list(range(len(specs)))
    return specs


# ---------------------------------------------------------------------------------------------- one run

#: one co-simulation per process at a time (FMU instance names are unique per process only, and
#: pythonfmu instances must not run in parallel threads); matters in a multi-threaded Dask worker
_ONE_AT_A_TIME = threading.Lock()


def run_one(spec: dict) -> dict:
    """One run of a sweep: co-simulate in a temporary folder (deleted afterwards) and return its row.

    Never raises for a failing run: its outcome is ``failed: <message>``.
    """
    with _ONE_AT_A_TIME:
        return _run_one(spec)


def _run_one(spec: dict) -> dict:
    from .run import run_scenario
    row = _blank_row(spec)
    t0 = time.perf_counter()
    tmp = tempfile.mkdtemp(prefix="cmgsim-run-")
    saved = tempfile.tempdir
    try:
        # fmpy unpacks every FMU it instantiates into tempfile.mkdtemp() and never removes it
        # (0.8 MB per FMU); pointed at this run's folder, the unpacked copies go with it.
        tempfile.tempdir = tmp
        res = run_scenario(spec["scenario"], spec["overrides"], out_dir=Path(tmp) / "run", step=spec["step"],
                           master=spec["master"], fmu_dir=spec["fmu_dir"], progress=False, figures=False,
                           compare_reference=False, stop_time=spec["stop_time"], inputs=spec["inputs"])
        row.update(outcome(res.columns, res.data, res.summary))
    except Exception as exc:     # a failed run is a row
        text = " ".join(str(exc).split()) or type(exc).__name__
        row["outcome"] = f"failed: {text}"
    finally:
        tempfile.tempdir = saved
        shutil.rmtree(tmp, ignore_errors=True)
        # pythonfmu appends each unpacked FMU's resources folder to sys.path: drop the deleted ones
        sys.path[:] = [p for p in sys.path if not p.startswith(tmp)]
        for p in [p for p in sys.path_importer_cache if p.startswith(tmp)]:
            del sys.path_importer_cache[p]
    row["wall_time_s"] = round(time.perf_counter() - t0, 4)
    return row


def _blank_row(spec: dict) -> dict:
    row = {"run_id": spec["run_id"], "draw": spec["draw"], "law": spec["law"], **spec["values"]}
    row.update({k: None for k in OUTCOME_COLUMNS})
    return row


def settling_time(t: np.ndarray, att_error: np.ndarray, band_rad: float = math.radians(SETTLE_DEG)):
    """Time from the start to the first point after which att_error stays <= band to the end.

    0.0 if it never exceeds the band, None if it has not settled at the end.
    """
    above = np.flatnonzero(~(np.asarray(att_error) <= band_rad))     # NaN counts as outside
    if above.size == 0:
        return 0.0
    if above[-1] == len(t) - 1:
        return None
    return float(t[above[-1] + 1] - t[0])


def envelope_array(applied: dict, cmg: str):
    """The CmgArray's geometry from the parameters it applied."""
    hw = [float(applied[f"{cmg}.h_wheel[{i}]"]) for i in range(1, 5)]
    return pyramid(hw, math.degrees(float(applied[f"{cmg}.skew_angle"])))


def outcome(columns: list[str], data: np.ndarray, summary: dict) -> dict:
    """The outcome columns of a run from its result (see the module docstring)."""
    from .reference import roles
    from .run import column
    r = roles(summary["fmus"])
    t = data[:, 0]
    m = column(columns, data, f"{r['steering']}.m")
    h = column(columns, data, f"{r['cmg']}.h")
    array = envelope_array(summary["parameters"], r["cmg"])
    hn = np.linalg.norm(h, axis=1)
    ext = np.array([envelope_extent(array, x) if n > 1e-12 else np.inf for x, n in zip(h, hn)])
    out = {"outcome": "ok", "min_m": float(np.min(m)), "max_h": float(np.max(hn)),
           "max_h_frac": float(np.max(hn / ext))}
    sing = np.flatnonzero(m < SINGULAR_M)
    if sing.size:
        i = int(sing[0])
        env = float(ext[i]) if math.isfinite(ext[i]) else None      # h = 0: no direction, but inside
        out.update(t_first_singular=float(t[i]), h_at_first_singular=float(hn[i]),
                   envelope_at_first_singular=env,
                   outcome="internal_singularity" if env is None or hn[i] < INTERNAL_FRACTION * env
                   else "saturation")
    if "spacecraft" in r:
        att = column(columns, data, f"{r['spacecraft']}.att_error")
        out["final_att_error"] = float(att[-1])
        out["settling_time"] = settling_time(t, att)
    return out


# ---------------------------------------------------------------------------------------------- runs.csv

def _cell(x) -> str:
    if x is None:
        return ""
    if isinstance(x, float):
        return repr(x)
    return str(x)


def read_rows(path) -> tuple[list[str], list[dict]]:
    """(header, rows as {column: text}) of a runs.csv; a last line cut off mid-write is ignored."""
    text = Path(path).read_text(encoding="utf-8")
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    lines = list(csv.reader(text.splitlines()))
    if not lines:
        return [], []
    header, rows = lines[0], []
    for line in lines[1:]:
        if len(line) == len(header):
            rows.append(dict(zip(header, line)))
    return header, rows


class RowWriter:
    """Appends rows to runs.csv, one flush per row, so an interruption loses no finished run."""

    def __init__(self, path: Path, columns: list[str]):
        self.columns = columns
        new = not path.is_file() or path.stat().st_size == 0
        if not new:
            text = path.read_text(encoding="utf-8")
            if not text.endswith("\n"):            # a row cut off mid-write: drop it (it is run again)
                with open(path, "r+", encoding="utf-8") as fh:
                    fh.truncate(len(text[: text.rfind("\n") + 1].encode("utf-8")))
        self.fh = open(path, "a", newline="", encoding="utf-8")
        self.writer = csv.writer(self.fh, lineterminator="\n")
        if new:
            self.writer.writerow(columns)
            self.fh.flush()

    def write(self, row: dict):
        self.writer.writerow([_cell(row.get(c)) for c in self.columns])
        self.fh.flush()

    def close(self):
        self.fh.close()


# ---------------------------------------------------------------------------------------------- running

@dataclass
class SweepResult:
    out_dir: Path
    total: int          #: runs in the sweep
    skipped: int        #: already in runs.csv (resume)
    ran: int            #: run now
    failed: int         #: of those, outcome failed
    wall_time_s: float
    workers: str
    complete: bool


class Bar:
    """A one-line progress bar on stderr when it is a terminal; silent otherwise."""

    def __init__(self, total: int, done: int = 0, enabled: bool | None = None):
        self.total, self.done, self.failed = total, done, 0
        self.start_done, self.t0 = done, time.perf_counter()
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.last = 0.0
        self.show(force=True)

    def update(self, failed: bool):
        self.done += 1
        self.failed += int(failed)
        self.show()

    def show(self, force: bool = False):
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self.last < 0.2 and self.done < self.total:
            return
        self.last = now
        frac = self.done / max(self.total, 1)
        ran = self.done - self.start_done
        eta = ""
        if ran and self.done < self.total:
            left = (now - self.t0) / ran * (self.total - self.done)
            eta = f"  eta {left / 60:.0f} min" if left >= 90 else f"  eta {left:.0f} s"
        bad = f"  {self.failed} failed" if self.failed else ""
        sys.stderr.write(f"\r[{'#' * int(25 * frac):<25}] {self.done}/{self.total} runs{bad}{eta}   ")
        sys.stderr.flush()

    def close(self):
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


def _failed_row(spec: dict, message: str) -> dict:
    row = _blank_row(spec)
    row["outcome"] = "failed: " + " ".join(message.split())
    return row


def _run_pool(specs: list[dict], workers: int, emit):
    """Run specs in a process pool, at most `workers` at a time; emit(row) as each finishes.

    A worker process that dies (a crash inside an FMU) breaks the pool: the runs that were in
    flight are then run again one at a time in a new pool, and one that kills its worker alone
    becomes a failed row.
    """
    import multiprocessing
    from collections import deque
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ctx = multiprocessing.get_context("spawn")     # fresh interpreters: no FMU state inherited
    pending, suspects = deque(specs), deque()
    while pending or suspects:
        solo = bool(suspects)
        source, limit = (suspects, 1) if solo else (pending, workers)
        pool = ProcessPoolExecutor(max_workers=limit, mp_context=ctx)
        inflight = {}
        try:
            while source or inflight:
                while source and len(inflight) < limit:
                    spec = source.popleft()
                    inflight[pool.submit(run_one, spec)] = spec
                done, _ = wait(inflight, return_when=FIRST_COMPLETED)
                for fut in done:
                    if isinstance(fut.exception(), BrokenProcessPool):
                        raise BrokenProcessPool
                    spec = inflight.pop(fut)
                    emit(fut.result() if fut.exception() is None else _failed_row(spec, repr(fut.exception())))
                if solo:
                    break          # back to the outer loop: the next suspect gets a fresh pool too
        except BrokenProcessPool:
            for fut, spec in inflight.items():
                if fut.done() and fut.exception() is None:
                    emit(fut.result())
                elif solo:
                    emit(_failed_row(spec, "the worker process died during this run (a crash inside an FMU?)"))
                else:
                    suspects.append(spec)
            inflight = {}
        finally:
            pool.shutdown(wait=not inflight, cancel_futures=True)


def _run_dask(specs: list[dict], scheduler, emit):
    """Run specs on a Dask distributed cluster (an address or a Client); emit(row) as each finishes."""
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise SweepError("--scheduler needs dask.distributed: pip install 'dask[distributed]' "
                         "(or the project's [sweep] extra)") from None
    own = not isinstance(scheduler, Client)
    if own:
        try:
            client = Client(scheduler, timeout=20)
        except (OSError, TimeoutError, ValueError) as exc:
            raise SweepError(f"--scheduler {scheduler}: cannot reach a Dask scheduler there ({exc})") from None
    else:
        client = scheduler
    try:
        futures = client.map(run_one, specs, key=[f"cmgsim-run-{s['run_id']}-{os.getpid()}-{id(specs)}"
                                                   for s in specs], pure=False)
        by_key = {f.key: s for f, s in zip(futures, specs)}
        for fut in as_completed(futures):
            try:
                row = fut.result()
            except Exception as exc:       # e.g. KilledWorker: a run that kept killing its workers
                row = _failed_row(by_key[fut.key], f"{type(exc).__name__}: {exc}")
            emit(row)
            fut.release()
    finally:
        if own:
            client.close()


def _sha256(*parts: bytes) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(hashlib.sha256(p).digest())
    return h.hexdigest()


def _physics_hash() -> str:
    from .build import ROOT
    files = sorted((ROOT / "cmgphysics").glob("*.py")) + sorted((ROOT / "fmus").rglob("*.py"))
    return _sha256(*(str(f.relative_to(ROOT)).encode() + b"\0" + f.read_bytes() for f in files))


#: modification time given to a sweep's FMU copies: run_scenario's rebuild check (ensure_fmus) then
#: leaves them alone even when a source file is saved while the sweep runs (workers rebuilding one
#: folder at once would corrupt it, and the runs would no longer all use the same FMUs)
_FROZEN_MTIME = 4102444800     # 2100-01-01


def _snapshot_fmus(fmu_dir, dest: Path) -> Path:
    from .run import ensure_fmus
    src = ensure_fmus(Path(fmu_dir))
    dest.mkdir(parents=True, exist_ok=True)
    for f in sorted(Path(src).glob("*.fmu")):
        shutil.copy2(f, dest / f.name)
        os.utime(dest / f.name, (_FROZEN_MTIME, _FROZEN_MTIME))
    return dest


def run_sweep(sweep_path, out_dir=None, workers: int | None = None, scheduler=None, resume: bool = False,
              limit: int | None = None, fmu_dir="build/fmus", progress: bool | None = None) -> SweepResult:
    """Run (or continue) a sweep; see the module docstring and `cmgsim sweep --help`.

    ``scheduler``: None for a local process pool of ``workers`` (default os.cpu_count()) processes,
    else a Dask scheduler address (or a dask.distributed.Client).  ``limit``: run at most this many
    of the runs not yet in runs.csv (the rest is left for ``resume``).
    Raises SweepError for a mistake in the sweep file or the request, before anything runs.
    """
    sw = load_sweep(sweep_path, fmu_dir)
    out = Path(out_dir) if out_dir is not None else Path("out") / Path(sweep_path).stem
    csv_path, meta_path = out / "runs.csv", out / "sweep.json"
    meta = {"sweep": str(Path(sweep_path).resolve()), "description": sw.description,
            "scenario": str(sw.scenario), "runs": sw.total, "seed": sw.seed,
            "sweep_sha256": _sha256(sw.text.encode()),
            "scenario_sha256": _sha256(sw.scenario.read_bytes()), "physics_sha256": _physics_hash(),
            "columns": sw.columns, "internal_fraction": INTERNAL_FRACTION, "singular_m": SINGULAR_M,
            "settle_deg": SETTLE_DEG}
    done: set[int] = set()
    if csv_path.is_file() and csv_path.stat().st_size > 0:
        if not resume:
            raise SweepError(f"{csv_path} exists: pass --resume to continue that sweep, or choose another --out")
        old = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
        for key, what in (("sweep_sha256", f"the sweep file {sweep_path}"), ("scenario_sha256",
                          f"the scenario {sw.scenario}"), ("physics_sha256", "the physics sources "
                          "(cmgphysics/, fmus/)")):
            if old.get(key) != meta[key]:
                raise SweepError(f"{out}: cannot resume: {what} changed since its rows were written; "
                                 f"start a new --out")
        header, rows = read_rows(csv_path)
        if header != sw.columns:
            raise SweepError(f"{csv_path}: its columns are not this sweep's; start a new --out")
        done = {int(r["run_id"]) for r in rows}
    if scheduler is None:
        workers = (os.cpu_count() or 1) if workers is None else workers
        if workers < 1:
            raise SweepError(f"--workers {workers}: need at least 1")
    out.mkdir(parents=True, exist_ok=True)
    fmus = out / "fmus"
    if not (resume and all((fmus / f"{m}.fmu").is_file() for m in ("CmgArray", "SteeringLaw", "Spacecraft"))):
        _snapshot_fmus(fmu_dir, fmus)
    meta["fmus"] = {f.name: _sha256(f.read_bytes()) for f in sorted(fmus.glob("*.fmu"))}
    meta_path.write_text(json.dumps(meta, indent=2) + "\n")

    todo = [s for s in run_specs(sw, fmus) if s["run_id"] not in done]
    if limit is not None:
        todo = todo[:max(limit, 0)]
    writer = RowWriter(csv_path, sw.columns)
    bar = Bar(sw.total, len(done), progress)
    failed = 0
    ran = 0

    def emit(row):
        nonlocal failed, ran
        writer.write(row)
        ran += 1
        bad = str(row["outcome"]).startswith("failed")
        failed += bad
        bar.update(bad)

    t0 = time.perf_counter()
    try:
        if todo:
            if scheduler is None:
                _run_pool(todo, min(workers, len(todo)), emit)
            else:
                _run_dask(todo, scheduler, emit)
    finally:
        bar.close()
        writer.close()
    label = f"{workers} worker process{'es' if workers != 1 else ''}" if scheduler is None else \
        f"Dask scheduler {scheduler if isinstance(scheduler, str) else 'client'}"
    return SweepResult(out, sw.total, len(done), ran, failed, round(time.perf_counter() - t0, 3), label,
                       len(done) + ran == sw.total)


# ---------------------------------------------------------------------------------------------- command line

def cmd_sweep(args) -> int:
    from .cli import UsageError
    if args.workers is not None and args.scheduler:
        raise UsageError("give --workers or --scheduler, not both (a Dask cluster has its own workers)")
    try:
        res = run_sweep(args.sweep, args.out, args.workers, args.scheduler, args.resume, args.limit, args.fmus)
    except SweepError as exc:
        raise UsageError(str(exc)) from None
    except KeyboardInterrupt:
        out = Path(args.out) if args.out else Path("out") / Path(args.sweep).stem
        print(f"cmgsim: interrupted; the finished runs are in {out}/runs.csv: continue with --resume",
              file=sys.stderr)
        return 130
    print(f"{args.sweep}: {res.ran} run(s) in {res.wall_time_s:.1f} s on {res.workers}"
          + (f", {res.skipped} already in runs.csv" if res.skipped else "")
          + f"; {res.failed} failed; {res.skipped + res.ran}/{res.total} done")
    print(f"  wrote {res.out_dir}/runs.csv" + ("" if res.complete else "; the rest with --resume")
          + f"; `cmgsim report {res.out_dir}` for the table")
    return 0


def cmd_report(args) -> int:
    from .cli import UsageError
    from .report import ReportError, write_report
    try:
        table, figures = write_report(Path(args.dir))
    except ReportError as exc:
        raise UsageError(str(exc)) from None
    print(table, end="")
    print(f"wrote {Path(args.dir) / 'report.md'}" + "".join(f", {p}" for p in figures))
    return 0


def add_commands(subparsers) -> None:
    """Add the `sweep` and `report` sub-commands to cmgsim's argparse subparsers."""
    s = subparsers.add_parser("sweep", help="Monte Carlo sweep: many co-simulations of one scenario",
                              description="Run every run of a sweep file (see sweeps/) as an independent "
                                          "co-simulation; rows stream to OUT/runs.csv.")
    s.add_argument("sweep", help="sweep TOML file (see sweeps/)")
    s.add_argument("--out", help="output folder (default out/<sweep name>)")
    s.add_argument("--workers", type=int, help="local worker processes (default: one per core)")
    s.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on an existing Dask distributed cluster instead, e.g. tcp://host:8786")
    s.add_argument("--resume", action="store_true", help="continue OUT/runs.csv, skipping the run_ids in it")
    s.add_argument("--limit", type=int, metavar="N", help="run at most N of the remaining runs")
    s.add_argument("--fmus", default="build/fmus", help="folder of the built FMUs (built there if missing)")
    s.set_defaults(func=cmd_sweep)

    r = subparsers.add_parser("report", help="per-law table and figures of a sweep's runs.csv",
                              description="Turn DIR/runs.csv into a per-law table (printed and written to "
                                          "DIR/report.md) and figures (DIR/*.png).")
    r.add_argument("dir", help="a sweep's output folder (holding runs.csv)")
    r.set_defaults(func=cmd_report)
