"""The co-simulation master: load the wired FMUs with fmpy, initialize, step, checkpoint.

Reads top to bottom like fmpy's own simulate path, after orchestrator.wiring has
resolved the scenario against the FMUs' model descriptions: instantiate, set
parameters, initialize with consistent outputs, then step (set inputs, doStep,
read outputs).  orchestrator.recorder turns each communication point into a row.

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

import contextlib
import math
from pathlib import Path

import numpy as np

from .scenario import Scenario, ScenarioError
from .wiring import Instance, Wiring


class SimulationError(RuntimeError):
    """An FMU failed during the run; the message names it, the time and its log."""


#: the FMI 2.0 types the master exchanges, each through its own fmi2Get*/fmi2Set* call (an FMU may give
#: an Integer and a Real the same value reference)
TYPES = ("Real", "Integer", "Boolean")


class CoSimulation(Wiring):
    """A wired set of FMU instances for one scenario, run through FMI."""

    def __init__(self, scen: Scenario, fmu_dir: Path, overrides: list[tuple[str, object]] = (),
                 reuse: bool = False):
        super().__init__(scen, fmu_dir, overrides)
        #: whether setup takes instances kept by an earlier CoSimulation of the same FMU files and instance
        #: names, and close keeps them, reset (orchestrator.fmi.keep): a sweep's runs in one worker
        self.reuse = reuse
        #: Gauss-Seidel: the connected inputs whose value over the step that ended now is kept as
        #: well (the recorder's columns applied:<instance.input>)
        self.applied_inputs = [] if scen.master == "jacobi" else [
            (i.name, n) for i in self.instances.values() for n in i.names("input") if (i.name, n) in self.links]
        self.stepped_with = [math.nan] * len(self.applied_inputs)   # their values; NaN before the first step
        self._capture = {}      # instance -> [(position in self.stepped_with, position among its inputs)]
        for k, (i, n) in enumerate(self.applied_inputs):
            self._capture.setdefault(i, []).append((k, self.instances[i].names("input").index(n)))
        #: the latest value of every output, one flat vector; self.index says where each one is
        self.index = {(i.name, n): k for k, (i, n) in enumerate(
            (i, n) for i in self.instances.values() for n in i.names("output"))}
        self.latest: list[float] = [0.0] * len(self.index)
        self._ops: dict = {}

    @property
    def values(self) -> dict[tuple[str, str], float]:
        """{(instance, output): latest value}."""
        return dict(zip(self.index, self.latest))

    # ------------------------------------------------------------------ FMI calls
    def _call(self, inst: Instance, what: str, fn, *args):
        from fmpy.fmi1 import FMICallException
        from .fmi import messages
        try:
            return fn(*args)
        except FMICallException as exc:
            logged = "; ".join(m.replace("\n", " ") for status, m in messages(inst.name) if status >= 2 and m) \
                or "no message logged"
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

    def _check(self, inst: Instance, what: str, status: int):
        if status > 1:      # above fmi2Warning; what fmpy's wrapper would raise as FMICallException
            from fmpy.fmi1 import FMICallException
            self._call(inst, what, self._raise, FMICallException(what, status))

    @staticmethod
    def _raise(exc):
        raise exc

    def _setter(self, inst: Instance, names: tuple):
        """A compiled fmi2Set* of these inputs from their sources (cached per instance and names).

        The FMI calls go straight to the FMU's functions with value-reference and value
        arrays made once, one call per type, and only for values that changed (_Setter);
        linked inputs are gathered from self.latest, a list: numpy's per-call overhead would
        cost more than these few values.
        """
        key = ("set", inst.name, names)
        op = self._ops.get(key)
        if op is None:
            op = self._ops[key] = _Setter(self, inst, names)
        return op

    def _reader(self, inst: Instance):
        """The compiled fmi2Get* of all of an instance's outputs, one call per type (_Reader).

        An evaluation plan may need only some of them, but one call for all costs less than
        a call per group, and an output read before its inputs were set is read again after
        they are (the set changes the instance's version) before anything uses it.
        """
        key = ("get", inst.name)
        op = self._ops.get(key)
        if op is None:
            op = self._ops[key] = _Reader(self, inst, tuple(inst.names("output")))
        return op

    def _set_inputs(self, inst: Instance, t: float, names=None):
        names = tuple(inst.names("input") if names is None else names)
        if names:
            self._setter(inst, names)(t)

    def _evaluate(self, t: float, targets=None):
        """Read outputs in dependency order, setting the inputs they depend on first.

        ``targets``: only the outputs these keys need (default: all outputs).
        """
        key = None if targets is None else tuple(targets)
        plan = self._plans.get(key)
        if plan is None:
            needed, stack = set(), list(self.order if targets is None else targets)
            while stack:
                k = stack.pop()
                if k not in needed:
                    needed.add(k)
                    stack.extend(self.direct[k])
            plan = self._plans[key] = [(self._setter(inst, tuple(feeds)) if feeds else None,
                                        self._reader(inst)) for inst, feeds, outs in self._groups(needed)]
        for setter, reader in plan:
            if setter is not None:
                setter(t)
            reader()

    # ------------------------------------------------------------------ lifecycle
    def setup(self):
        """Instantiate, apply parameters, initialize with consistent outputs."""
        from .fmi import instantiate
        self.t = self.scen.start_time
        for inst in self.instances.values():
            inst.fmu, inst.log = self._call(inst, "instantiate", instantiate, inst.path, inst.name, inst.md, True,
                                            self.reuse)
            inst.forget_inputs()
            with self._refusals():
                self._call(inst, "setupExperiment", inst.fmu.setupExperiment, None, self.scen.start_time,
                           self.scen.stop_time)
                mine = [(n, v) for (i, n), v in self.params.items() if i == inst.name]
                if mine:
                    self._set(inst, [n for n, _ in mine], [v for _, v in mine])
                self._call(inst, "enterInitializationMode", inst.fmu.enterInitializationMode)
        with self._refusals():
            self._evaluate(self.t)
            for inst in self.instances.values():
                self._set_inputs(inst, self.t)
                self._call(inst, "exitInitializationMode", inst.fmu.exitInitializationMode)
                inst.version += 1       # its outputs may change on leaving initialization
            self._evaluate(self.t)
        self._check_setup()
        self.applied = self._applied_parameters()

    @contextlib.contextmanager
    def _refusals(self):
        """A call failing while the FMUs are set up: if an FMU logged an error, it refused what it was
        given, and _check_setup names it with its message instead of naming the call.

        cmgsim's FMUs fail the first call that evaluates a refused value with fmi2Error (fmus/base.py):
        in the set-up that is the first fmi2GetReal of the refusing FMU's outputs, so the set-up stops
        there and no FMU downstream sees its NaN outputs."""
        try:
            yield
        except SimulationError:
            self._check_setup()
            raise

    def _check_setup(self):
        """An error logged while initializing: an FMU refused the parameters or inputs given.

        The FMU that refused first is the cause (an FMU that logs a refusal without failing the call
        goes on, and its NaN outputs then make the FMUs it feeds refuse their inputs): it is named with
        its own message, the others only as consequences.
        """
        from .fmi import first_error
        refused = sorted((i for i in self.instances.values() if first_error(i.name) is not None),
                         key=lambda i: first_error(i.name))
        if not refused:
            return
        cause, *after = refused
        text = f"{self.scen.path}: FMU {cause.name} ({cause.md.modelName}) rejected its set-up: " + \
            "; ".join(m for status, m in cause.log if status >= 3)
        if after:
            text += " (in consequence: " + "; ".join(m for i in after for status, m in i.log if status >= 3) + ")"
        raise ScenarioError(text)

    def _applied_parameters(self) -> dict[str, object]:
        """{instance.parameter: its value in the FMU}, in modelDescription order; one get per instance and type."""
        out = {}
        for inst in self.instances.values():
            names = inst.names("parameter")
            values = {}
            for typ in TYPES:
                mine = [n for n in names if inst.variables[n].type == typ]
                if mine:
                    values.update(zip(mine, getattr(inst.fmu, f"get{typ}")([inst.vr(n) for n in mine])))
            out.update((f"{inst.name}.{n}", values[n]) for n in names)
        return out

    def _stepping(self):
        """Per instance, in stepping order: (instance, sources of its inputs, setter, fmi2DoStep, reader)."""
        plan = self._ops.get("stepping")
        if plan is None:
            order = self.instances if self.scen.master == "jacobi" else self.step_order
            plan = self._ops["stepping"] = []
            for name in order:
                inst = self.instances[name]
                ins, outs = tuple(inst.names("input")), tuple(inst.names("output"))
                sources = tuple(self.links[(name, n)] for n in ins if (name, n) in self.links)
                plan.append((inst, sources, self._setter(inst, ins) if ins else None, inst.fmu.dll.fmi2DoStep,
                             self._reader(inst) if outs else None))
        return plan

    def step(self, h: float):
        """One communication step from self.t to self.t + h."""
        t = self.t
        plan = self._stepping()
        if self.scen.master == "jacobi":
            for _, _, setter, _, _ in plan:
                if setter is not None:
                    setter(t)
            for inst, _, _, do_step, _ in plan:
                self._check(inst, "doStep", do_step(inst.fmu.component, t, h, 1))
                inst.version += 1
            self.t = t + h
            for _, _, _, _, reader in plan:      # one exchange, as fmpy's SSP runner and Ecos do
                if reader is not None:
                    reader()
            return
        A, capture = self.stepped_with, self._capture
        for inst, sources, setter, do_step, reader in plan:
            if sources:   # newest values: outputs already at t + h, feedthrough chains re-evaluated
                self._evaluate(t, sources)
            if setter is not None:
                setter(t)
            for k, i in capture.get(inst.name, ()):
                A[k] = float(inst.sent[i])
            self._check(inst, "doStep", do_step(inst.fmu.component, t, h, 1))
            inst.version += 1
            if reader is not None:
                reader()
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
        for i, n, v in state["values"]:
            self.latest[self.index[(i, n)]] = v
        for inst in self.instances.values():     # set every input again at the next exchange
            inst.forget_inputs()

    def close(self):
        """Terminate and free the instances; with ``reuse``, keep those that terminated normally, reset,
        for the next CoSimulation (an instance that failed is freed)."""
        from .fmi import keep, release
        self._ops.clear()       # they call into the instances freed below
        self._plans.clear()
        for inst in self.instances.values():
            release(inst.name)
            if inst.fmu is not None:
                try:
                    inst.fmu.terminate()
                    ended = True
                except Exception:
                    ended = False
                if not (ended and self.reuse and keep(inst.path, inst.name, inst.fmu)):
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


class _Setter:
    """fmi2SetReal/Integer/Boolean of some inputs of one instance, compiled (CoSimulation._setter).

    A type's values are sent only if one differs from what the instance's inputs were last set
    to (an input keeps its value until set again); a change, like a step, advances
    ``Instance.version``, which tells the readers whether the instance's outputs can have changed.
    """

    def __init__(self, sim: CoSimulation, inst: Instance, names: tuple):
        from fmpy import fmi2
        self.sim, self.inst = sim, inst
        inputs = inst.names("input")
        self.groups = []
        for typ in TYPES:
            ctype, fn = getattr(fmi2, f"fmi2{typ}"), f"fmi2Set{typ}"
            mine = [n for n in names if inst.variables[n].type == typ]
            if not mine:
                continue
            conv = float if typ == "Real" else bool if typ == "Boolean" else int
            keys = [(inst.name, n) for n in mine]
            linked = [(k, sim.index[sim.links[key]]) for k, key in enumerate(keys) if key in sim.links]
            sigs = [(k, sim.signals[key]) for k, key in enumerate(keys) if key in sim.signals]
            values = [conv(0)] * len(mine)
            for k, sig in sigs:     # constant signals once; the others at every call
                values[k] = conv(sig.at(0.0))
            varying = [(k, sig) for k, sig in sigs if sig.time.size > 1]
            self.groups.append((values, conv, linked, varying, getattr(inst.fmu.dll, fn),
                                (fmi2.fmi2ValueReference * len(mine))(*(inst.vr(n) for n in mine)),
                                (ctype * len(mine))(), len(mine), [inputs.index(n) for n in mine]))

    def __call__(self, t: float):
        latest, inst = self.sim.latest, self.inst
        for values, conv, linked, varying, fn, vr, val, n, slots in self.groups:
            for k, j in linked:
                values[k] = conv(latest[j])
            for k, sig in varying:
                values[k] = conv(sig.at(t))
            sent = inst.sent
            if values == [sent[i] for i in slots]:
                continue
            val[:] = values
            self.sim._check(inst, "set" + fn.__name__[7:], fn(inst.fmu.component, vr, n, val))
            for i, x in zip(slots, values):
                sent[i] = x
            inst.version += 1


class _Reader:
    """fmi2GetReal/Integer/Boolean of some outputs of one instance into CoSimulation.latest, one call per
    type, compiled (CoSimulation._reader).  latest holds every value as a float (an Integer or Boolean
    exactly), which the setters convert back to the type of the input they feed.

    Skipped when the instance has neither stepped nor received a new input value since this
    reader last read it: its outputs are then the ones already in latest.
    """

    def __init__(self, sim: CoSimulation, inst: Instance, names: tuple):
        from fmpy import fmi2
        self.sim, self.inst, self.seen = sim, inst, None
        self.groups = []
        for typ in TYPES:
            mine = [n for n in names if inst.variables[n].type == typ]
            if mine:
                self.groups.append((f"get{typ}", getattr(inst.fmu.dll, f"fmi2Get{typ}"),
                                    (fmi2.fmi2ValueReference * len(mine))(*(inst.vr(n) for n in mine)),
                                    (getattr(fmi2, f"fmi2{typ}") * len(mine))(), len(mine),
                                    [sim.index[(inst.name, n)] for n in mine], typ != "Real"))

    def __call__(self):
        inst = self.inst
        if self.seen == inst.version:
            return
        latest = self.sim.latest
        for what, fn, vr, val, n, dest, convert in self.groups:
            self.sim._check(inst, what, fn(inst.fmu.component, vr, n, val))
            for d, x in zip(dest, val):
                latest[d] = float(x) if convert else x
        self.seen = inst.version
