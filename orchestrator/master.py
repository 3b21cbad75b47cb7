"""The co-simulation master: load FMUs with fmpy, wire them, initialize, step, record.

Reads top to bottom like fmpy's own simulate path: resolve the scenario against
the FMUs' model descriptions (every name checked before anything runs),
instantiate, set parameters, initialize with consistent outputs, then loop
(set inputs, doStep, read outputs, record).

Ordering.  Outputs are evaluated in a topological order of the *variables*: an
output that depends directly on an input (ModelStructure/Outputs dependencies)
is read only after that input was set from its source.  At every communication
point this gives consistent outputs, including the initial ones.

Masters.  Jacobi is the textbook one that fmpy's SSP runner and Ecos use: every
FMU steps with the inputs set at the last exchange, then all outputs are read
and passed on once.  A direct-feedthrough output read after the step still
reflects the inputs before it, so its effect reaches the next FMU one step late.
Gauss-Seidel (the default) steps the FMUs one after another (in the order in
which their outputs first appear in the evaluation order) and gives each the
newest values: before an FMU steps, the feedthrough chain that feeds it is
re-evaluated with the outputs already advanced to t + h, and after every step
the outputs are made consistent again in dependency order.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from graphlib import CycleError, TopologicalSorter
from pathlib import Path

import numpy as np

from .scenario import ELEMENT, Scenario, ScenarioError, check_experiment, input_signal


class SimulationError(RuntimeError):
    """An FMU failed during the run; the message names it, the time and its log."""


@dataclass
class Instance:
    """One FMU instance and what the master knows of its variables."""

    name: str
    path: Path
    md: object
    variables: dict = field(default_factory=dict)       # scalar name -> ScalarVariable
    log: list = field(default_factory=list)
    fmu: object = None

    def names(self, causality: str) -> list[str]:
        """Scalar names of one causality, in modelDescription order (cached)."""
        cache = self.__dict__.setdefault("_names", {})
        if causality not in cache:
            cache[causality] = [n for n, v in self.variables.items() if v.causality == causality]
        return cache[causality]

    def vr(self, name: str) -> int:
        return self.variables[name].valueReference

    def expand(self, base: str) -> list[str]:
        """Scalar names of ``base`` (a scalar, an element, or a whole vector/matrix)."""
        if base in self.variables:
            return [base]
        return [n for n in self.variables if n.split("[")[0] == base and "[" in n]


def _fmu_path(scen: Scenario, model: str, fmu_dir: Path) -> Path:
    if model.endswith(".fmu"):
        p = Path(model)
        return p if p.is_absolute() else (scen.path.parent / p)
    return fmu_dir / f"{model}.fmu"


def _recorded_guid(path: Path) -> str | None:
    """The GUID cmgsim's build stored in the FMU (orchestrator.build.GUID_RECORD), if any."""
    import zipfile
    from .build import GUID_RECORD
    with zipfile.ZipFile(path) as z:
        return z.read(GUID_RECORD).decode().strip() if GUID_RECORD in z.namelist() else None


class CoSimulation:
    """A wired set of FMU instances for one scenario."""

    def __init__(self, scen: Scenario, fmu_dir: Path, overrides: list[tuple[str, object]] = ()):
        from fmpy import read_model_description
        self.scen = scen
        check_experiment(scen)
        self.instances: dict[str, Instance] = {}
        for inst, model in scen.fmus.items():
            path = _fmu_path(scen, model, Path(fmu_dir))
            if not path.is_file():
                raise scen.error(f"instance {inst}: no FMU at {path}", inst)
            try:
                md = read_model_description(str(path))
            except Exception as exc:
                raise scen.error(f"instance {inst}: {path} is not a readable FMU ({exc})", inst) from None
            if md.coSimulation is None:
                raise scen.error(f"instance {inst}: {path} has no co-simulation interface", inst)
            built_for = _recorded_guid(path)
            if built_for is not None and built_for != md.guid:
                raise scen.error(f"instance {inst}: the GUID of {path.name}'s modelDescription.xml ({md.guid}) does "
                                 f"not match the GUID its binary and resources were built with ({built_for})", inst)
            self.instances[inst] = Instance(inst, path, md, {v.name: v for v in md.modelVariables})
        self.links: dict[tuple[str, str], tuple[str, str]] = {}      # destination -> source
        self._resolve_connections()
        self.params: dict[tuple[str, str], object] = {}
        for key, value in scen.parameters.items():
            self._add_parameter(key, value, f'"{key}"')
        for key, value in overrides:
            self._add_parameter(key, value, None, origin=f"--set {key}")
        self.signals = {}
        self._resolve_inputs()
        self._plan()
        self.columns = ["time"] + [f"{i.name}.{n}" for i in self.instances.values()
                                   for n in i.names("input") + i.names("output")]
        self.values: dict[tuple[str, str], float] = {}

    @property
    def models(self) -> dict[str, str]:
        """{instance: model name}."""
        return {name: inst.md.modelName for name, inst in self.instances.items()}

    # ------------------------------------------------------------------ resolution (no simulation yet)
    def _split(self, ref: str, where: str, needle: str | None = None) -> tuple[Instance, str]:
        m = ELEMENT.match(ref)
        inst, base = m.group(1), m.group(2) + (m.group(3) or "").replace(" ", "")
        if inst not in self.instances:
            raise self.scen.error(f"{where}: unknown instance {inst!r} (instances: {', '.join(self.instances)})",
                                  needle or ref)
        return self.instances[inst], base

    def _resolve_connections(self):
        for src, dst, text in self.scen.connections:
            def fail(msg):
                return self.scen.error(f"connection {src} -> {dst}: {msg}", text)
            si, sbase = self._split(src, f"connection {src} -> {dst}", text)
            di, dbase = self._split(dst, f"connection {src} -> {dst}", text)
            snames, dnames = si.expand(sbase), di.expand(dbase)
            if not snames:
                raise fail(f"{si.name} has no variable {sbase!r}")
            if not dnames:
                raise fail(f"{di.name} has no variable {dbase!r}")
            for inst, names, causality in ((si, snames, "output"), (di, dnames, "input")):
                for n in names:
                    if inst.variables[n].causality != causality:
                        raise fail(f"{inst.name}.{n} is an {inst.variables[n].causality}, not an {causality}")
            if len(snames) != len(dnames):
                raise fail(f"{len(snames)} source element(s) but {len(dnames)} destination element(s)")
            for s_, d in zip(snames, dnames):
                if (di.name, d) in self.links:
                    raise fail(f"{di.name}.{d} is already connected")
                self.links[(di.name, d)] = (si.name, s_)

    def _add_parameter(self, key: str, value, needle, origin: str | None = None):
        where = origin or f"parameter {key}"
        if not ELEMENT.match(key):
            raise self.scen.error(f"{where}: {key!r} is not of the form instance.variable", needle)
        inst, base = self._split(key, where)
        names = inst.expand(base)
        if not names:
            raise self.scen.error(f"{where}: {inst.name} has no variable {base!r}", needle)
        for n in names:
            if inst.variables[n].causality != "parameter":
                raise self.scen.error(f"{where}: {inst.name}.{n} is an {inst.variables[n].causality}, "
                                      f"not a parameter", needle)
        flat = np.ravel(np.asarray(value, dtype=object)) if isinstance(value, list) else [value]
        if len(flat) != len(names):
            raise self.scen.error(f"{where}: {len(names)} value(s) needed, got {len(flat)}", needle)
        for n, x in zip(names, flat):
            typ = inst.variables[n].type
            if isinstance(x, bool) and typ != "Boolean" or not isinstance(x, (int, float, bool)):
                raise self.scen.error(f"{where}: {n} needs a number, got {x!r}", needle)
            if typ == "Integer" and float(x) != int(x):
                raise self.scen.error(f"{where}: {n} is an Integer, got {x!r}", needle)
            if not np.isfinite(float(x)):
                raise self.scen.error(f"{where}: {n} = {x!r} must be finite", needle)
            self.params[(inst.name, n)] = x

    def _resolve_inputs(self):
        for key, value in self.scen.inputs.items():
            if not ELEMENT.match(key):
                raise self.scen.error(f"input {key!r} is not of the form instance.variable", key)
            inst, base = self._split(key, f"input {key}")
            names = inst.expand(base)
            if not names or any(inst.variables[n].causality != "input" for n in names):
                raise self.scen.error(f"input {key}: {inst.name} has no input {base!r}", key)
            for n, sig in zip(names, input_signal(self.scen, key, value, len(names))):
                if (inst.name, n) in self.links:
                    raise self.scen.error(f"input {key}: {inst.name}.{n} is also connected; give one or the "
                                          f"other", key)
                self.signals[(inst.name, n)] = sig
        for inst in self.instances.values():
            for n in inst.names("input"):
                if (inst.name, n) not in self.links and (inst.name, n) not in self.signals:
                    raise self.scen.error(f"input {inst.name}.{n} is neither connected nor given a value in "
                                          f"[inputs]", f"{inst.name} =")

    def _plan(self):
        """Evaluation order of outputs (variable level) and the Gauss-Seidel stepping order."""
        deps, self.input_deps = {}, {}
        for inst in self.instances.values():
            direct = {u.variable.name: [d.name for d in (u.dependencies or [])] for u in inst.md.outputs}
            for out in inst.names("output"):
                inputs = direct.get(out, inst.names("input"))
                self.input_deps[(inst.name, out)] = inputs
                deps[(inst.name, out)] = {self.links[(inst.name, i)] for i in inputs if (inst.name, i) in self.links}
        try:
            self.order = list(TopologicalSorter(deps).static_order())
        except CycleError as exc:
            raise self.scen.error(f"algebraic loop through direct-feedthrough outputs: {exc.args[1]}") from None
        self.level = {}
        for key in self.order:
            self.level[key] = 1 + max((self.level[d] for d in deps[key]), default=-1)
        self.step_order = list(dict.fromkeys(i for i, _ in self.order))
        self.step_order += [i for i in self.instances if i not in self.step_order]
        self.direct = deps
        self._full_plan = self._groups(set(self.order))

    # ------------------------------------------------------------------ FMI calls
    def _call(self, inst: Instance, what: str, fn, *args):
        from fmpy.fmi1 import FMICallException
        try:
            return fn(*args)
        except FMICallException as exc:
            logged = "; ".join(m for status, m in inst.log if status >= 2 and m) or "no message logged"
            raise SimulationError(f"FMU {inst.name} ({inst.md.modelName}) failed in {what} at t = "
                                  f"{self.t:g} s: {logged}") from exc

    def _set(self, inst: Instance, names: list[str], values: list):
        plan = inst.__dict__.setdefault("_set_plans", {}).get(tuple(names))
        if plan is None:      # value references grouped by type, once per list of names
            plan = []
            for typ, setter, convert in (("Real", inst.fmu.setReal, float), ("Integer", inst.fmu.setInteger, int),
                                         ("Boolean", inst.fmu.setBoolean, bool)):
                idx = [i for i, n in enumerate(names) if inst.variables[n].type == typ]
                if idx:
                    plan.append((setter, convert, idx, [inst.vr(names[i]) for i in idx]))
            inst._set_plans[tuple(names)] = plan
        for setter, convert, idx, vrs in plan:
            self._call(inst, "set", setter, vrs, [convert(values[i]) for i in idx])

    def _input_value(self, key, t: float) -> float:
        return self.values[self.links[key]] if key in self.links else self.signals[key].at(t)

    def _set_inputs(self, inst: Instance, t: float, names=None):
        names = inst.names("input") if names is None else names
        if names:
            self._set(inst, names, [self._input_value((inst.name, n), t) for n in names])

    def _read(self, inst: Instance, names: list[str]):
        vals = self._call(inst, "getReal", inst.fmu.getReal, [inst.vr(n) for n in names])
        for n, v in zip(names, vals):
            self.values[(inst.name, n)] = v

    def _groups(self, keys) -> list[tuple[Instance, list[str], list[str]]]:
        """(instance, inputs to set, outputs to read) in dependency order, one group per instance and level.

        The level of an output is the length of the longest chain of direct dependencies
        behind it, so every source of a group is read in an earlier group.
        """
        groups: dict[tuple[int, str], tuple[list, list]] = {}
        for key in self.order:
            if key not in keys:
                continue
            inst_name, out = key
            inst = self.instances[inst_name]
            feeds, outs = groups.setdefault((self.level[key], inst_name), ([], []))
            outs.append(out)
            feeds.extend(i for i in self.input_deps[key] if i not in feeds)
        return [(self.instances[i], feeds, outs) for (_, i), (feeds, outs) in sorted(groups.items(),
                key=lambda item: (item[0][0], list(self.instances).index(item[0][1])))]

    def _evaluate(self, t: float, targets=None):
        """Read outputs in dependency order, setting the inputs they depend on first.

        ``targets``: only the outputs these keys need (default: all outputs).
        """
        if targets is None:
            plan = self._full_plan
        else:
            needed, stack = set(), list(targets)
            while stack:
                k = stack.pop()
                if k not in needed:
                    needed.add(k)
                    stack.extend(self.direct[k])
            plan = self._groups(needed)
        for inst, feeds, outs in plan:
            if feeds:
                self._set_inputs(inst, t, feeds)
            self._read(inst, outs)

    # ------------------------------------------------------------------ lifecycle
    def setup(self):
        """Instantiate, apply parameters, initialize with consistent outputs."""
        from .fmi import instantiate
        self.t = self.scen.start_time
        for inst in self.instances.values():
            inst.fmu, inst.log = self._call(inst, "instantiate", instantiate, inst.path, inst.name, inst.md)
            self._call(inst, "setupExperiment", inst.fmu.setupExperiment, None, self.scen.start_time,
                       self.scen.stop_time)
            mine = [(n, v) for (i, n), v in self.params.items() if i == inst.name]
            if mine:
                self._set(inst, [n for n, _ in mine], [v for _, v in mine])
            self._call(inst, "enterInitializationMode", inst.fmu.enterInitializationMode)
        self._evaluate(self.t)
        for inst in self.instances.values():
            self._set_inputs(inst, self.t)
            self._call(inst, "exitInitializationMode", inst.fmu.exitInitializationMode)
        self._evaluate(self.t)
        for inst in self.instances.values():
            rejected = [m for status, m in inst.log if status >= 3]
            if rejected:    # an error while initializing: the FMU refused the parameters or inputs given
                raise ScenarioError(f"{self.scen.path}: FMU {inst.name} ({inst.md.modelName}) rejected its "
                                    f"set-up: {'; '.join(rejected)}")
        self.applied = self._applied_parameters()

    def _applied_parameters(self) -> dict[str, object]:
        out = {}
        for inst in self.instances.values():
            for n in inst.names("parameter"):
                typ = inst.variables[n].type
                getter = {"Real": inst.fmu.getReal, "Integer": inst.fmu.getInteger,
                          "Boolean": inst.fmu.getBoolean}[typ]
                out[f"{inst.name}.{n}"] = getter([inst.vr(n)])[0]
        return out

    def step(self, h: float):
        """One communication step from self.t to self.t + h."""
        t = self.t
        if self.scen.master == "jacobi":
            for inst in self.instances.values():
                self._set_inputs(inst, t)
            for inst in self.instances.values():
                self._call(inst, "doStep", inst.fmu.doStep, t, h)
            self.t = t + h
            for inst in self.instances.values():      # one exchange, as fmpy's SSP runner and Ecos do
                self._read(inst, inst.names("output"))
            return
        else:
            for name in self.step_order:
                inst = self.instances[name]
                sources = [self.links[(name, n)] for n in inst.names("input") if (name, n) in self.links]
                if sources:   # newest values: outputs already at t + h, feedthrough chains re-evaluated
                    self._evaluate(t, sources)
                self._set_inputs(inst, t)
                self._call(inst, "doStep", inst.fmu.doStep, t, h)
                self._read(inst, inst.names("output"))
        self.t = t + h
        self._evaluate(self.t)

    # ------------------------------------------------------------------ checkpoints
    def get_state(self) -> dict:
        """Everything needed to continue from self.t: each FMU's serialized state and the master's."""
        import base64
        fmus = {}
        for inst in self.instances.values():
            st = self._call(inst, "getFMUstate", inst.fmu.getFMUstate)
            blob = self._call(inst, "serializeFMUstate", inst.fmu.serializeFMUstate, st)
            self._call(inst, "freeFMUstate", inst.fmu.freeFMUstate, st)
            fmus[inst.name] = {"guid": inst.md.guid, "state": base64.b64encode(bytes(blob)).decode("ascii")}
        return {"t": self.t, "values": [[i, n, v] for (i, n), v in self.values.items()], "fmus": fmus}

    def set_state(self, state: dict):
        """Restore get_state()'s snapshot into instances that went through setup()."""
        import base64
        for name, entry in state["fmus"].items():
            inst = self.instances[name]
            if entry["guid"] != inst.md.guid:
                raise ScenarioError(f"FMU {name}: {inst.path} is not the FMU the checkpoint was taken with "
                                    f"(GUID {inst.md.guid}, checkpoint {entry['guid']}); was it rebuilt?")
            blob = base64.b64decode(entry["state"])
            st = self._call(inst, "deSerializeFMUstate", inst.fmu.deSerializeFMUstate, blob)
            self._call(inst, "setFMUstate", inst.fmu.setFMUstate, st)
            self._call(inst, "freeFMUstate", inst.fmu.freeFMUstate, st)
        self.t = state["t"]
        self.values = {(i, n): v for i, n, v in state["values"]}

    def row(self) -> list[float]:
        """time, then every input and output in the order of self.columns."""
        plan = self.__dict__.get("_row_plan")
        if plan is None:    # (key into self.values, or the input signal) per column
            plan = self._row_plan = []
            for inst in self.instances.values():
                for n in inst.names("input"):
                    key = (inst.name, n)
                    plan.append((self.links[key], None) if key in self.links else (None, self.signals[key]))
                plan.extend(((inst.name, n), None) for n in inst.names("output"))
        t, values = self.t, self.values
        return [t] + [values[key] if sig is None else sig.at(t) for key, sig in plan]

    def close(self):
        from .fmi import release
        for inst in self.instances.values():
            release(inst.name)
            if inst.fmu is not None:
                try:
                    inst.fmu.terminate()
                except Exception:
                    pass
                try:
                    inst.fmu.freeInstance()
                except Exception:
                    pass
                inst.fmu = None


def communication_points(start: float, stop: float, h: float) -> np.ndarray:
    """start, start + h, ..., stop (the last step shortened to land on stop)."""
    n = int(np.floor((stop - start) / h + 1e-9))
    pts = start + h * np.arange(n + 1)
    if stop - pts[-1] > 1e-9 * max(1.0, abs(stop)):
        pts = np.append(pts, stop)
    return pts
