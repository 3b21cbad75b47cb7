"""The wiring of a scenario: its FMUs' model descriptions read and every name in it resolved.

Nothing runs here and no FMU is loaded: the instances, connections, parameters and
input signals of a scenario are checked against the model descriptions (every name,
causality, type and element count), and the order in which outputs must be evaluated
is derived from the FMUs' declared direct dependencies (ModelStructure/Outputs).  A
command that only needs to know that a scenario is sound (a sweep's check, an SSP
export, ``cmgsim describe``) stops here; orchestrator.master runs what this wired.

Ordering.  Outputs are evaluated in a topological order of the *variables*: an
output that depends directly on an input is read only after that input was set
from its source.  At every communication point this gives consistent outputs,
including the initial ones.  Each output's level is the length of the longest
chain of direct dependencies behind it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from graphlib import CycleError, TopologicalSorter
from pathlib import Path

import numpy as np

from .errors import did_you_mean, normal_name
from .scenario import (ARRAY, ARRAY_PARAMETERS, ELEMENT, GEOMETRY, TOTAL_MOMENTUM, InputSignal, Scenario,
                       ScenarioError, check_experiment, input_signal)

@dataclass
class Instance:
    """One FMU instance and what the master knows of its variables."""

    name: str
    path: Path
    md: object
    variables: dict = field(default_factory=dict)       # scalar name -> ScalarVariable
    log: list = field(default_factory=list)
    fmu: object = None
    #: counts the changes of what its outputs depend on (steps, new input values, state restores)
    version: int = 0
    #: the value each input (by position in names("input")) was last set to; None: not known
    sent: list = None

    def forget_inputs(self):
        """The master no longer knows what the inputs hold (after instantiation or a state restore)."""
        self.sent = [None] * len(self.names("input"))
        self.version += 1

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
        elements = self.__dict__.get("_elements")
        if elements is None:        # {vector base name: its elements in modelDescription order}, made once
            elements = self._elements = {}
            for n in self.variables:
                if "[" in n:
                    elements.setdefault(n.split("[")[0], []).append(n)
        return list(elements.get(base, ()))


def fmu_path(scen: Scenario, model: str, fmu_dir: Path) -> Path:
    """The .fmu file of an instance's [fmus] entry: a path (relative to the scenario) or a model of fmu_dir."""
    if model.endswith(".fmu"):
        p = Path(model)
        return p if p.is_absolute() else (scen.path.parent / p)
    return fmu_dir / f"{model}.fmu"


def scenario_geometry(scen: Scenario, overrides=()) -> str | None:
    """The geometry key the scenario's built-in array models are built for: [array] geometry, or
    --set array.geometry=KEY on top (ScenarioError naming the choices for another key)."""
    from cmgphysics.kinematics import GEOMETRIES
    key = scen.geometry
    for name, value in overrides:
        if name == f"{ARRAY}.{GEOMETRY}" and ARRAY not in scen.fmus:
            if value not in GEOMETRIES:
                raise scen.error(f"--set {name}={value}: no such array; choose one of {', '.join(GEOMETRIES)}")
            key = value
    return key


def scenario_models(scen: Scenario, overrides=()) -> dict[str, str]:
    """{instance: model} of [fmus], each built-in model of the array (CmgArray, SteeringLaw) replaced by
    its variant for the scenario's geometry (scenario_geometry: CmgArray_roof6); .fmu paths as given."""
    from .build import FMUS, spec_of
    key = scenario_geometry(scen, overrides)
    out = {}
    for inst, model in scen.fmus.items():
        spec = None if model.endswith(".fmu") else spec_of(model)
        if key is not None and spec is not None and spec.per_geometry:
            base = next(s for s in FMUS if s.folder == spec.folder)
            if spec.geometry not in (None, key):
                raise scen.error(f"instance {inst}: {model} is built for the {spec.geometry} array, but [array] "
                                 f"geometry is {key!r}; name the model {base.model}, and [array] picks its "
                                 f"variant", inst)
            model = base.for_geometry(key).model
        out[inst] = model
    return out


def builtin_models(scen: Scenario, overrides=()) -> list[str]:
    """The built-in models the scenario runs (scenario_models without its .fmu paths and the names that
    are no built-in model, which the wiring reports with the scenario's line), for
    orchestrator.build.ensure_fmus."""
    from .build import spec_of
    return [m for m in scenario_models(scen, overrides).values() if not m.endswith(".fmu") and spec_of(m)]


def _differences(a: dict, b: dict) -> str:
    """What differs between two geometry records (orchestrator.fmi.recorded_geometry), in words."""
    if a == b:              # (most often: both FMUs built for one geometry)
        return ""
    if a["n"] != b["n"]:
        return f"{a['n']} gimbals against {b['n']}"
    if a["parametric"] != b["parametric"]:
        one, other = (a, b) if a["parametric"] else (b, a)
        return f"the {one['name']} has a skew angle parameter, the {other['name']} a fixed table"
    for i, (u, v) in enumerate(zip(a["units"], b["units"]), start=1):
        if not np.allclose(u, v, rtol=0.0, atol=1e-12):
            return (f"unit {i}: gimbal axis {u[0]} and spin axis {u[1]} against {v[0]} and {v[1]} (at their "
                    f"default skew angles, {a['skew_deg']:g} and {b['skew_deg']:g} deg)")
    return ""


def _law_names() -> dict[str, int]:
    from cmgphysics.steering import LAW_NAMES
    return LAW_NAMES


#: Integer parameters that may also be given by name, (model, variable) -> {name: value}
NAMED = {("SteeringLaw", "law"): _law_names}


def named_value(model: str, variable: str, value):
    """``value`` of parameter ``variable`` (a scalar name) of ``model``, a name turned into its code
    (NAMED: steering.law = "dsea" is 8, so are "DSEA" and errors.normal_name's other spellings); any
    other value as it is.  ValueError naming the choices
    for a name the parameter does not take.  Every place that takes a law, by code or by name,
    resolves it here."""
    from .reference import base_model
    model = base_model(model)            # SteeringLaw_roof6 takes the names SteeringLaw takes
    if not isinstance(value, str) or (model, variable) not in NAMED:
        return value
    choices = NAMED[(model, variable)]()
    name = normal_name(value)       # DSEA, "scaled null motion": forgiven
    if name not in choices:
        raise ValueError(f"{variable} = {value!r} is none of its choices{did_you_mean(value, choices)} "
                         f"(choose one of: " + ", ".join(f"{c} {n}" for n, c in choices.items()) + ")")
    return choices[name]


def _looks_like_degrees(var, x: float) -> str:
    """For an angle (unit rad) outside the range its model description declares that would be inside
    it in degrees: what to say ("rad is outside ...; it looks like degrees ..."); else ""."""
    low, high = (None if b is None else float(b) for b in (var.min, var.max))
    if var.unit != "rad" or (low is None and high is None):
        return ""
    inside = lambda v: (low is None or v >= low) and (high is None or v <= high)  # noqa: E731
    if inside(x) or not inside(np.radians(x)):
        return ""
    span = f"[{'-inf' if low is None else f'{low:.6g}'}, {'inf' if high is None else f'{high:.6g}'}]"
    return (f"rad is outside its range {span} rad; it looks like degrees: {x:g} deg is "
            f"{np.radians(x):.10g} rad")


class Wiring:
    """A scenario resolved against its FMUs' model descriptions (no FMU loaded)."""

    def __init__(self, scen: Scenario, fmu_dir: Path, overrides: list[tuple[str, object]] = ()):
        from .fmi import described
        self.scen = scen
        check_experiment(scen)
        self.instances: dict[str, Instance] = {}
        #: {instance: the array its FMU was built for (orchestrator.fmi.recorded_geometry)}, for the FMUs
        #: that model the CMG array
        self.geometries: dict[str, dict] = {}
        #: {instance: the inputs (base names) its FMU may leave unconnected (orchestrator.fmi.recorded_optional_inputs)}
        self.optional: dict[str, set[str]] = {}
        for inst, model in scenario_models(scen, overrides).items():
            path = fmu_path(scen, model, Path(fmu_dir))
            if not path.is_file():
                raise scen.error(f"instance {inst}: no FMU at {path}", inst)
            try:
                md, built_for, optional, record = described(path)
            except Exception as exc:
                raise scen.error(f"instance {inst}: {path} is not a readable FMU ({exc})", inst) from None
            if md.coSimulation is None:
                raise scen.error(f"instance {inst}: {path} has no co-simulation interface", inst)
            if built_for is not None and built_for != md.guid:
                raise scen.error(f"instance {inst}: the GUID of {path.name}'s modelDescription.xml ({md.guid}) does "
                                 f"not match the GUID its binary and resources were built with ({built_for})", inst)
            self.instances[inst] = Instance(inst, path, md, {v.name: v for v in md.modelVariables})
            self.optional[inst] = optional
            if record is not None:
                self.geometries[inst] = record
        self._check_same_array(scenario_geometry(scen, overrides))
        self.links: dict[tuple[str, str], tuple[str, str]] = {}      # destination -> source
        self.link_text: dict[tuple[str, str], str] = {}    #: destination -> its connection as written
        self._resolve_connections()
        self.params: dict[tuple[str, str], object] = {}
        self.origin: dict[tuple[str, str], str] = {}    #: where each value in params was given
        self._shared: set[tuple[str, str]] = set()      #: given to every model of the array at once
        for key, value in scen.array.items():
            self._add_array_parameter(key, value, f"[array] {key}", key)
        for key, value in scen.parameters.items():
            self._add_parameter(key, value, f'"{key}"')
        set_inputs = {}         # --set of inputs: constant values, as in [inputs]
        for key, value in overrides:
            if key == f"{ARRAY}.{GEOMETRY}" and ARRAY not in self.instances:
                continue                    # picked the models (scenario_models)
            if key.split(".", 1)[0] == ARRAY and ARRAY not in self.instances:
                self._add_array_parameter(key.split(".", 1)[1], value, f"--set {key}", None)
            elif self._names_inputs(key):
                set_inputs.pop(key, None)
                set_inputs[key] = value
            else:
                self._add_parameter(key, value, None, origin=f"--set {key}")
        #: what the run should say at its start, though it runs: a deliberate mismatch of the array and its model
        self.warnings: list[str] = []
        self._check_array_agreement()
        self.signals = {}
        self._resolve_inputs(set_inputs)
        self._plan()

    @property
    def models(self) -> dict[str, str]:
        """{instance: model name}."""
        return {name: inst.md.modelName for name, inst in self.instances.items()}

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
                types = si.variables[s_].type, di.variables[d].type
                if types[0] != types[1]:
                    raise fail(f"{si.name}.{s_} is a {types[0]}, {di.name}.{d} a {types[1]}")
                if (di.name, d) in self.links:
                    raise fail(f"{di.name}.{d} is already connected")
                self.links[(di.name, d)] = (si.name, s_)
                self.link_text[(di.name, d)] = text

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
            try:
                x = named_value(inst.md.modelName, n, x)
            except ValueError as exc:
                raise self.scen.error(f"{where}: {exc}", needle) from None
            if isinstance(x, bool) and typ != "Boolean" or not isinstance(x, (int, float, bool)):
                raise self.scen.error(f"{where}: {n} needs a number, got {x!r}", needle)
            if typ == "Integer" and float(x) != int(x):
                raise self.scen.error(f"{where}: {n} is an Integer, got {x!r}", needle)
            if not math.isfinite(float(x)):
                raise self.scen.error(f"{where}: {n} = {x!r} must be finite", needle)
            degrees = _looks_like_degrees(inst.variables[n], float(x))
            if degrees:
                raise self.scen.error(f"{where}: {n} = {x!r} {degrees}", needle)
            self.params[(inst.name, n)] = x
            self.origin[(inst.name, n)] = where
            self._shared.discard((inst.name, n))

    def _check_same_array(self, key: str | None):
        """Every FMU that models the CMG array must be built for the same array (the same geometry record:
        number of gimbals, unit table, skew angle a parameter or not); two that are not, e.g. a CmgArray
        and a SteeringLaw built separately for different geometries, are refused, naming both FMUs and
        what differs; with [array] geometry = ``key`` (or --set array.geometry), they must be built for that
        one.  (Values of the skew angle and the wheels: _check_array_agreement.)"""
        from cmgphysics.kinematics import GEOMETRIES
        if key is not None and not self.geometries:
            raise self.scen.error(f"[array] geometry = {key!r}: no instance models the CMG array (a built-in "
                                  f"CmgArray or SteeringLaw, or an FMU cmgsim built for an array)", GEOMETRY)
        for inst, record in self.geometries.items():
            if key is not None and record["key"] != key:
                raise self.scen.error(f"instance {inst}: {self.instances[inst].path} is built for the "
                                      f"{record['name']} ({record['key']}), but [array] geometry is {key!r} "
                                      f"(the {GEOMETRIES[key].name})", inst)
        items = list(self.geometries.items())
        for inst, record in items[1:]:
            first, ref = items[0]
            why = _differences(ref, record)
            if why:
                def which(i, r):
                    return f"{i} = {self.instances[i].path} is built for the {r['name']} ({r['key']})"
                raise self.scen.error(f"the FMUs do not model the same CMG array: {which(first, ref)}, "
                                      f"{which(inst, record)}: {why}; build both for one geometry "
                                      f"([array] geometry, or `cmgsim build --array KEY`)", inst)

    def array_models(self) -> list[Instance]:
        """The instances that model the CMG array: those with h_wheel (and skew_angle, unless the geometry
        is a fixed table, ARRAY_PARAMETERS)."""
        return [i for i in self.instances.values() if i.expand(ARRAY_PARAMETERS[0])]

    def _add_array_parameter(self, base: str, value, where: str, needle):
        """[array] base = value (or --set array.base=value): the value for every model of the array;
        total_momentum = H gives each model's n wheels H / n each."""
        if base == TOTAL_MOMENTUM:
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
                raise self.scen.error(f"{where} = {value!r} must be a positive number (N.m.s)", needle)
            for inst in self.array_models():
                n = len(inst.expand(ARRAY_PARAMETERS[0]))
                self._add_parameter(f"{inst.name}.{ARRAY_PARAMETERS[0]}", [value / n] * n, needle, origin=where)
                self._shared.update((inst.name, name) for name in inst.expand(ARRAY_PARAMETERS[0]))
            return
        if base not in ARRAY_PARAMETERS:
            raise self.scen.error(f"{where}: {base!r} is not a parameter of the array; expected "
                                  f"{', '.join(ARRAY_PARAMETERS)} or {TOTAL_MOMENTUM}", needle)
        models = self.array_models()
        if not models:
            raise self.scen.error(f"{where}: no instance models the CMG array (none has "
                                  f"{' and '.join(ARRAY_PARAMETERS)})", needle)
        for inst in models:
            if not inst.expand(base):
                what = self.geometries.get(inst.name, {}).get("name", inst.md.modelName)
                raise self.scen.error(f"{where}: {inst.name} ({inst.md.modelName}) has no {base}: the {what} is a "
                                      f"fixed table", needle)
            self._add_parameter(f"{inst.name}.{base}", value, needle, origin=where)
            self._shared.update((inst.name, n) for n in inst.expand(base))

    def _check_array_agreement(self):
        """The array and the steering law's model of it must agree on the geometry, unless each was given
        its own value on purpose: a value left at an FMU's default, or given to one of them only while
        [array] gave the other, is a mistake, named here.  A deliberate mismatch is one of
        ``self.warnings``, with both values."""
        models = self.array_models()
        for base in ARRAY_PARAMETERS:
            names = [i.expand(base) for i in models]
            if len(models) < 2 or len({len(n) for n in names}) > 1 or not all(names):
                continue          # different sizes: the connections refuse the pairing
            differ = False
            for k in range(len(names[0])):
                seen = []
                for inst, ns in zip(models, names):
                    key = (inst.name, ns[k])
                    given = key in self.params
                    value = float(self.params[key]) if given else float(inst.variables[ns[k]].start)
                    seen.append((inst, ns[k], value, self.origin[key] if given else "its FMU's default",
                                 given and key not in self._shared))
                if len({v for _, _, v, _, _ in seen}) > 1 and not all(own for *_, own in seen):
                    listed = "; ".join(f"{i.name}.{n} = {v!r} ({o})" for i, n, v, o, _ in seen)
                    raise self.scen.error(
                        f"the array and its model disagree: {listed}; give the geometry once, in [array] or "
                        f"with --set {ARRAY}.{base}=..., or each instance its own value for a deliberate "
                        f"mismatch", f"{base}")
                differ = differ or len({v for _, _, v, _, _ in seen}) > 1
            if differ:
                given = [[float(self.params[(inst.name, n)]) for n in ns] for inst, ns in zip(models, names)]
                values = "; ".join(f"{inst.name}.{base} = {v if len(v) > 1 else v[0]!r} "
                                   f"({self.origin[(inst.name, ns[0])]})" for inst, ns, v in zip(models, names, given))
                self.warnings.append(f"the steering law models another array than the one it steers: {values}; "
                                     f"its torque will not be the one requested (give the geometry once, in "
                                     f"[array] or with --set {ARRAY}.{base}=..., for one array)")

    def _names_inputs(self, key: str) -> bool:
        """Whether instance.variable ``key`` names inputs (a scalar, an element or a whole vector)."""
        m = ELEMENT.match(key)
        inst = self.instances.get(m.group(1)) if m else None
        names = inst.expand(m.group(2) + (m.group(3) or "").replace(" ", "")) if inst else []
        return bool(names) and all(inst.variables[n].causality == "input" for n in names)

    def _resolve_inputs(self, set_inputs: dict | None = None):
        """The signal of every unconnected input: the scenario's [inputs], then the command line's --set
        of inputs (``set_inputs``, {instance.input: value}, later entries winning)."""
        given = [(key, value, None) for key, value in self.scen.inputs.items()]
        given += [(key, value, f"--set {key}") for key, value in (set_inputs or {}).items()]
        for key, value, origin in given:
            if not ELEMENT.match(key):
                raise self.scen.error(f"input {key!r} is not of the form instance.variable", key)
            inst, base = self._split(key, f"input {key}")
            names = inst.expand(base)
            if not names or any(inst.variables[n].causality != "input" for n in names):
                raise self.scen.error(f"input {key}: {inst.name} has no input {base!r}", key)
            for n, sig in zip(names, input_signal(self.scen, key, value, len(names), origin)):
                if (inst.name, n) in self.links:
                    conn = self.link_text[(inst.name, n)]
                    if origin:
                        raise ScenarioError(f"{origin}: {inst.name}.{n} is connected ({conn!r} in "
                                            f"{self.scen.path}); a connected input takes its source's "
                                            f"value, only an unconnected one can be set")
                    raise self.scen.error(f"input {key}: {inst.name}.{n} is also connected ({conn!r}); give "
                                          f"one or the other", key)
                self.signals[(inst.name, n)] = sig
        for inst in self.instances.values():
            for n in inst.names("input"):
                if (inst.name, n) in self.links or (inst.name, n) in self.signals:
                    continue
                if n.split("[")[0] not in self.optional[inst.name]:
                    raise self.scen.error(f"input {inst.name}.{n} is neither connected nor given a value in "
                                          f"[inputs]", f"{inst.name} =")
                start = inst.variables[n].start      # an optional input: its start value means none
                value = {"true": 1.0, "false": 0.0}.get(str(start).lower()) if inst.variables[n].type == "Boolean" \
                    else float(start)
                self.signals[(inst.name, n)] = InputSignal(np.array([self.scen.start_time]), np.array([value]))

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
        self._plans = {}        # targets -> compiled evaluation plan (see _evaluate)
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
            feeds, outs = groups.setdefault((self.level[key], inst_name), ([], []))
            outs.append(out)
            feeds.extend(i for i in self.input_deps[key] if i not in feeds)
        return [(self.instances[i], feeds, outs) for (_, i), (feeds, outs) in sorted(groups.items(),
                key=lambda item: (item[0][0], list(self.instances).index(item[0][1])))]

