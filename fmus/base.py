"""The shared FMI 2.0 base of the cmgsim slaves (pythonfmu 0.7).

Each FMU declares its interface once, as data (:class:`Var` rows in
``INTERFACE``), and implements three hooks:

``configure()``
    validate the parameters and (re)build the model; called before the first
    output is read or step is taken, and again whenever a parameter changes
    before initialization ends.
``compute_outputs()``
    fill the outputs from the state and the current inputs.
``advance(t, dt)``
    integrate the state from t to t + dt.

and, where needed, ``start()`` (initialization ends) and ``internal_state()`` /
``restore_internal_state()`` for state that is not a registered variable.

What this base adds to pythonfmu, once for every slave:

* vector variables as FMI structured names (``x[1]``, ``I[2,3]``) backed by numpy
  arrays, registered from the table;
* units (``unit`` attributes and ``UnitDefinitions``), ``initial`` attributes,
  ``variability="fixed"`` parameters, and a complete ``ModelStructure``
  (Outputs with their direct dependencies, InitialUnknowns), which pythonfmu
  does not write and ``fmpy validate`` requires;
* bounds: a row's ``low``/``high`` become the ``min``/``max`` attributes, and
  :meth:`CmgSlave.checked` refuses what lies outside them, so that a tool's
  parameter dialog and the slave apply one rule.  FMI 2.0's min and max are
  inclusive and have no exclusive form; for a strict bound (h_wheel > 0) the
  bound itself is declared, as is the usual practice, and the description says
  that it is excluded;
* lazy output evaluation: outputs are recomputed from the current inputs when
  they are read, so a direct-feedthrough output is right just after an input
  was set (what a Gauss-Seidel master needs);
* full state save and restore, internal integrator state included, and its
  serialization: a header line saying whose state it is, then JSON (floats round-trip exactly);
* fast ``get_*``/``set_*``: every variable's values live in one flat buffer per
  type, the arrays of ``self.v`` being views of it, and a get or set indexes the
  buffer at positions worked out once per list of references (pythonfmu's own
  call one getter per scalar); a value reference of the wrong type or of no
  variable is refused instead of raised;
* the compiled kernels (fmus/kernels.py, fmus/native/kernels.c), where a slave
  binds them (:meth:`CmgSlave.bind_kernels`): then do_step and the evaluation of
  the outputs are one C call each, which repeats the hooks' Python operation for
  operation and declines, leaving the hooks to run, wherever they would do
  anything else (refuse a value, take a path not compiled);
* the FMI 2.0 state machine (fmus/lifecycle.py): every entry point checks the instance's state,
  and a call it does not allow is refused and changes nothing;
* refusals: a non-finite value, a fixed parameter set after initialization, a bad value reference
  and a serialized state that is not this FMU's are refused at the call that brings them, with
  nothing changed; a tunable parameter set between steps is applied at once (``configure``), or
  refused with the old value kept;
* failures: a parameter ``configure`` rejects when initialization ends, or a state that becomes
  non-finite, is logged naming the variable and the value, and the instance enters the error state
  (its outputs NaN) or, during a step, step failed (its values those of the step's start).

Status codes.  pythonfmu 0.7's C++ wrapper ignores what these methods return,
except do_step's False, which gives fmi2Discard (with fmi2Terminated); a Python
exception gives fmi2Fatal *and corrupts the instance* -- the wrapper releases
the Python slave object while handling the exception and uses it again on the
next call, which ends in heap corruption.  It also passes no message to the host
without loggingOn.  So no exception leaves these slaves: a refusal is logged at
error level in the category lifecycle.REFUSED, a failure at error level in
logStatusError, and the FMU's linux64 binary (fmus/native/fmi2_front.c, in front
of pythonfmu's) turns the first into fmi2Error with the state unchanged and the
second into fmi2Error and the error state (fmi2Discard and step failed during
fmi2DoStep), passing error messages to the host whatever loggingOn.  (Under
pythonfmu's own binary, e.g. win64, only do_step's fmi2Discard tells, and the
message needs loggingOn.)
"""
from __future__ import annotations

import json
import math
import operator
from dataclasses import dataclass, field
from typing import Any, ClassVar
from xml.etree.ElementTree import Element, SubElement

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, Boolean
from pythonfmu.enums import Fmi2Status

from fmus import kernels, lifecycle

#: Units used by the slaves, as exponents of the SI base units (FMI 2.0 BaseUnit).
UNITS: dict[str, dict[str, int]] = {
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "s": {"s": 1},
    "1/s": {"s": -1},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "N.m.s": {"kg": 1, "m": 2, "s": -1},
    "(N.m.s)3": {"kg": 3, "m": 6, "s": -3},
    "kg.m2": {"kg": 1, "m": 2},
    "1": {},
}

CAUSALITY = {"parameter": Fmi2Causality.parameter, "input": Fmi2Causality.input,
             "output": Fmi2Causality.output}


class ModelError(ValueError):
    """A value the model cannot accept; the message names the variable and the value."""


@dataclass(frozen=True)
class Var:
    """One row of an FMU's interface table.

    name : base name (``gimbal_angle``); ``shape`` () for a scalar, (k,) for
        ``name[1]..name[k]``, (r, c) for ``name[1,1]..name[r,c]``.
    causality : "parameter", "input" or "output".
    start : default value (scalar or nested list matching shape).
    unit : one of :data:`UNITS`.
    kind : "Real", "Integer" or "Boolean".
    depends : for outputs, the inputs (base names) it depends on directly.
    low, high : bounds of every element (None: unbounded), declared as min and max.
    strict : the bounds themselves are refused (> low, < high); FMI's min and max
        cannot say so, the description does (:attr:`full_description`).
    optional : for inputs, its start value means "none" (no failure, no disturbance, no
        command), so a host may leave it unconnected; the description says so and the model
        description lists it (:func:`cmgsim_annotation`), which is how the orchestrator knows.
    tunable : for parameters, ``variability="tunable"``: a host may change it between steps (the
        slave applies it at once, or refuses it and keeps the value it had); the others are fixed
        when initialization ends.
    """

    name: str
    causality: str
    start: Any
    unit: str
    description: str
    shape: tuple = ()
    kind: str = "Real"
    depends: tuple = ()
    low: float | None = None
    high: float | None = None
    strict: bool = False
    optional: bool = False
    tunable: bool = False

    def _comparisons(self) -> str:
        """The bounds as comparisons: ">= 0", "> 0 and < 1.5707963267948966"; "" if none."""
        parts = [] if self.low is None else [f"{'>' if self.strict else '>='} {_number(self.low)}"]
        parts += [] if self.high is None else [f"{'<' if self.strict else '<='} {_number(self.high)}"]
        return " and ".join(parts)

    @property
    def rule(self) -> str:
        """The bounds as a refusal says them: "positive", ">= 0", "> 0 and < 1.5707963267948966"."""
        return "positive" if (self.low, self.high, self.strict) == (0, None, True) else self._comparisons()

    @property
    def full_description(self) -> str:
        """The description as the model description gives it: with a strict bound, what min and max cannot say."""
        text = self.description
        if self.strict and (self.low is not None or self.high is not None):
            which = " and ".join(w for w, b in (("min", self.low), ("max", self.high)) if b is not None)
            text += f"; must be {self._comparisons()}, {which} excluded"
        if self.optional:
            text += "; optional: left unconnected, it keeps its start value"
        return text

    @property
    def interval(self) -> str:
        """The bounds in interval notation, "(0, inf)", "[0, 8]"; "" if none."""
        if self.low is None and self.high is None:
            return ""
        lo = "(-inf" if self.low is None else ("(" if self.strict else "[") + _number(self.low)
        hi = "inf)" if self.high is None else _number(self.high) + (")" if self.strict else "]")
        return f"{lo}, {hi}"

    def breaks(self, x) -> bool:
        """Whether the value x (one element) breaks the bounds."""
        if self.low is not None and (x <= self.low if self.strict else x < self.low):
            return True
        return self.high is not None and (x >= self.high if self.strict else x > self.high)

    def elements(self):
        """(structured name, numpy index) of each scalar element, row-major."""
        if self.shape == ():
            yield self.name, ()
            return
        for idx in np.ndindex(*self.shape):
            yield f"{self.name}[{','.join(str(i + 1) for i in idx)}]", idx


def _number(x) -> str:
    """A bound as text: exact (repr round-trips), without a trailing ".0"."""
    return repr(float(x)).removesuffix(".0")


def interface_table(interface) -> list[dict]:
    """The interface as rows (for documentation and README tables)."""
    return [dict(name=v.name + ("" if not v.shape else "[" + ",".join(str(s) for s in v.shape) + "]"),
                 causality=v.causality + (", tunable" if v.tunable else ""), type=v.kind, unit=v.unit,
                 start=v.start, range=v.interval, description=v.full_description)
            for v in interface]


def _package_version() -> str:
    """cmgsim's version as pyproject.toml gives it, for the model descriptions (only read when an FMU
    is built)."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("cmgsim")
    except PackageNotFoundError:
        return "unknown"


def geometry_parameters(geometry, whose: str = "") -> tuple[Var, ...]:
    """The parameters that fix an array of a cmgphysics.kinematics.Geometry: each unit's wheel momentum
    and, for a parametric family (the pyramids, the roofs), the skew angle (``whose``: appended to their
    descriptions).  A fixed table (the box) has no skew angle to give, so no skew_angle parameter."""
    h_wheel = Var("h_wheel", "parameter", [1.0] * geometry.n, "N.m.s", f"wheel angular momentum of each unit{whose}",
                  (geometry.n,), low=0.0, strict=True)
    if not geometry.parametric:
        return (h_wheel,)
    return (h_wheel, Var("skew_angle", "parameter", math.radians(geometry.skew_deg), "rad",
                         f"{geometry.name} skew angle theta{whose}", low=0.0, high=math.pi / 2, strict=True))


def model_name(base: str, geometry) -> str:
    """The model name (class name, modelIdentifier, FMU file stem) of slave ``base`` built for a
    cmgphysics.kinematics.Geometry: ``base`` itself for the default geometry (CmgArray), else
    ``base_<key>`` (CmgArray_roof6): an FMI 2.0 model has fixed vector sizes, so each array is a model."""
    from cmgphysics.kinematics import DEFAULT_GEOMETRY
    return base if geometry.key == DEFAULT_GEOMETRY.key else f"{base}_{geometry.key}"


def split_model_name(name: str) -> tuple[str, object]:
    """(base, geometry) of a name :func:`model_name` makes: ("CmgArray", GEOMETRIES["roof6"]) for
    CmgArray_roof6, (name, None) for a name without a geometry's key (CmgArray, Spacecraft, another's)."""
    from cmgphysics.kinematics import GEOMETRIES
    base, _, key = name.rpartition("_")
    if base and key in GEOMETRIES and model_name(base, GEOMETRIES[key]) == name:
        return base, GEOMETRIES[key]
    return name, None


def geometry_variants(base: type, interface, description):
    """(slave_for, module __getattr__) for the module of a slave class ``base`` that models the array:
    ``slave_for(key)`` is the slave of geometry ``key`` (cmgphysics.kinematics.GEOMETRIES), named by
    :func:`model_name`: ``base`` itself for the default geometry, else a subclass with that geometry's
    ``interface(geometry)`` and ``description(geometry)``, made once per key; the module's
    ``__getattr__`` gives ``<base>_<key>`` by that name, as the build's shim imports it."""
    import functools

    from cmgphysics.kinematics import GEOMETRIES

    @functools.cache
    def slave_for(key: str) -> type:
        geometry = GEOMETRIES[key]
        name = model_name(base.__name__, geometry)
        if name == base.__name__:
            return base
        return type(name, (base,), {"__module__": base.__module__, "__qualname__": name, "GEOMETRY": geometry,
                                    "description": description(geometry), "INTERFACE": interface(geometry)})

    def module_getattr(name: str):
        of, geometry = split_model_name(name)
        if of == base.__name__ and geometry is not None:
            return slave_for(geometry.key)
        raise AttributeError(f"module {base.__module__!r} has no attribute {name!r}")
    return slave_for, module_getattr


#: the tool name under which the model description's VendorAnnotations carry what FMI 2.0 has no
#: attribute for: the array's geometry and the inputs that may be left unconnected
ANNOTATION_TOOL = "cmgsim"


def cmgsim_annotation(geometry, optional_inputs) -> Element | None:
    """<Tool name="cmgsim"><Interface>...</Interface></Tool>, for the model description's
    VendorAnnotations (the schema allows a Tool one element), so that a host can check an FMU without
    running it (None if there is nothing to say).  Interface holds:

    * <Geometry ...><Unit .../>...</Geometry>: the geometry an FMU was built for (None: not an array's
      FMU), its key, name, number of gimbals, whether the skew angle is a parameter, its default (deg)
      and the unit table (gimbal axis, spin axis at sigma = 0, body frame) at that default;
    * <OptionalInput name="..."/>: each input (base name) whose start value means none (Var.optional).
    """
    if geometry is None and not optional_inputs:
        return None
    tool = Element("Tool", name=ANNOTATION_TOOL)
    interface = SubElement(tool, "Interface")
    if geometry is not None:
        g = SubElement(interface, "Geometry", key=geometry.key, name=geometry.name, n=str(geometry.n),
                       parametric=str(geometry.parametric).lower(), skew_deg=_number(geometry.skew_deg),
                       source=geometry.source)
        for unit in geometry.units():
            SubElement(g, "Unit", gimbal_axis=" ".join(repr(x) for x in unit.gimbal_axis),
                       spin_axis=" ".join(repr(x) for x in unit.spin_axis))
    for name in optional_inputs:
        SubElement(interface, "OptionalInput", name=name)
    return tool


def geometry_text(geometry) -> str:
    """The geometry in words, for descriptions and documentation."""
    skew = (f"skew angle a parameter, default {_number(geometry.skew_deg)} deg" if geometry.parametric else
            "a fixed table, no skew angle")
    return f"{geometry.name} (geometry {geometry.key}: {geometry.n} gimbals, {skew}; {geometry.source})"


#: the states in which a get, a set is allowed (fmus.lifecycle), for the per-call check of _get and _set
_GETTABLE = lifecycle.ALLOWED["fmi2GetReal"]
_SETTABLE = lifecycle.ALLOWED["fmi2SetReal"]


def _reason(exc: Exception) -> str:
    """An exception as a message says it: a model's refusal as it is, anything else as an internal error."""
    model = isinstance(exc, (ModelError, ValueError, FloatingPointError, np.linalg.LinAlgError))
    return f"{exc}" if model else f"internal error {type(exc).__name__}: {exc}"


#: the numpy type of each FMI type's buffer (CmgSlave._buffer)
_DTYPES = {"Real": float, "Integer": np.int64, "Boolean": bool}
_SCALAR = {"Real": Real, "Integer": Integer, "Boolean": Boolean}


def _no_accessor(*_):
    """pythonfmu's per-variable getter and setter, which a CmgSlave never calls: its get_*/set_* read and
    write the buffers (pythonfmu's own would have called a getattr of the element's name)."""
    raise TypeError("a cmgsim slave's values are read and written through get_* and set_* (CmgSlave._get, _set)")


@dataclass(frozen=True)
class _Layout:
    """What every instance of a slave class registers and lays out the same way, made once per class
    (:func:`_layout`): each instance has its own buffers, copies of ``starts``, and shares the rest."""

    interface: tuple                #: the class's INTERFACE it was made from
    variables: dict                 #: pythonfmu's {value reference: ScalarVariable}, in INTERFACE order
    vars_by_name: dict              #: {base name: Var}
    starts: dict                    #: {kind: the start values of its buffer}
    views: tuple                    #: (base name, kind, first, end, shape): its values' place in the buffer
    index: dict                     #: {kind: {value reference: position in the buffer}}
    output_vrs: frozenset
    fixed_vrs: frozenset
    tunable_vrs: frozenset
    #: what CmgSlave._call made of each list of references, {"get"/"set": {kind: {vrs: ...}}}: the same for
    #: every instance, so kept from one to the next (a host passes the same lists to each)
    calls: dict = field(default_factory=lambda: {what: {kind: {} for kind in _DTYPES} for what in ("get", "set")})


_LAYOUTS: dict[type, _Layout] = {}


def _layout(cls) -> _Layout:
    """The _Layout of a slave class, made on its first instance (a sweep resets an instance, which makes a
    new one, at every run)."""
    layout = _LAYOUTS.get(cls)
    if layout is not None and layout.interface is cls.INTERFACE:
        return layout
    variables, index = {}, {kind: {} for kind in _DTYPES}
    outputs, fixed, tunable = set(), set(), set()
    starts, views = {kind: [] for kind in _DTYPES}, []
    for var in cls.INTERFACE:
        used = len(starts[var.kind])
        start = np.array(var.start, dtype=_DTYPES[var.kind]).reshape(var.shape)
        starts[var.kind].extend(start.ravel().tolist())
        views.append((var.name, var.kind, used, len(starts[var.kind]), var.shape))
        variability = ((Fmi2Variability.tunable if var.tunable else Fmi2Variability.fixed)
                       if var.causality == "parameter" else
                       Fmi2Variability.continuous if var.kind == "Real" else Fmi2Variability.discrete)
        for name, idx in var.elements():
            vr = len(variables)
            sv = _SCALAR[var.kind](name, causality=CAUSALITY[var.causality], variability=variability,
                                   description=var.full_description, getter=_no_accessor, setter=_no_accessor)
            sv.value_reference = vr
            variables[vr] = sv
            index[var.kind][vr] = used + (int(np.ravel_multi_index(idx, var.shape)) if var.shape else 0)
            if var.causality == "output":
                outputs.add(vr)
            elif var.causality == "parameter":
                (tunable if var.tunable else fixed).add(vr)
    layout = _LAYOUTS[cls] = _Layout(
        cls.INTERFACE, variables, {var.name: var for var in cls.INTERFACE},
        {kind: np.array(values, dtype=_DTYPES[kind]) for kind, values in starts.items()}, tuple(views), index,
        frozenset(outputs), frozenset(fixed), frozenset(tunable))
    return layout


class CmgSlave(Fmi2Slave):
    """Base of the cmgsim slaves; see the module docstring."""

    INTERFACE: ClassVar[tuple[Var, ...]] = ()
    #: the cmgphysics.kinematics.Geometry of a slave of the CMG array (None: the slave has none); the
    #: model description records it (cmgsim_annotation)
    GEOMETRY: ClassVar[Any] = None
    author = "cmgsim"
    license = "MIT"
    log_categories = {**Fmi2Slave.log_categories,
                      lifecycle.REFUSED: "A call or value refused with fmi2Error; the instance is as it was."}

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        layout = _layout(type(self))
        # pythonfmu's variables, made once per class (_layout) and registered here as register_variable would
        # (value reference = position in self.vars)
        self.vars.update(layout.variables)
        self._vars_by_name: dict[str, Var] = layout.vars_by_name
        self._time = 0.0
        self._initialized = False
        self._stale_params = True
        self._stale_outputs = True
        self._failure: str | None = None
        self._phase = "instantiated"          # the FMI state machine's state (fmus.lifecycle.STATES)
        # the compiled kernels bound to this instance (bind_kernels): step() and outputs(), or None, and
        # the memoryview through which they are given the time and the step
        self._kernel_step = self._kernel_outputs = self._kernel_io = None
        # every variable's values in one flat buffer per type, the arrays of self.v views of it: get/set
        # index the buffer (:meth:`_get`, :meth:`_set`) and the compiled kernels point into it (fmus.kernels)
        self._buffer = {kind: start.copy() for kind, start in layout.starts.items()}
        self.v: dict[str, np.ndarray] = {name: self._buffer[kind][a:b].reshape(shape)
                                         for name, kind, a, b, shape in layout.views}
        self._index: dict[str, dict[int, int]] = layout.index   # vr -> position in the buffer of its type
        # the memoryviews get/set index, and what they made of each list of references they were given:
        # {"get"/"set": {kind: {vrs: (positions, reads an output, sets a parameter, reader)}}} (_call)
        self._views = {kind: memoryview(buffer) for kind, buffer in self._buffer.items()}
        self._calls = layout.calls
        self._output_vrs, self._fixed_vrs, self._tunable_vrs = layout.output_vrs, layout.fixed_vrs, layout.tunable_vrs

    @classmethod
    def documentation_tables(cls) -> tuple:
        """Tables of the FMU's documentation beyond its variables: (title, text, column names, rows) each."""
        return ()

    # ------------------------------------------------------------------ hooks
    def configure(self):
        """Validate parameters and build the model (subclass hook)."""

    def compute_outputs(self):
        """Fill the outputs from state and inputs (subclass hook)."""

    def start(self):
        """Called once when initialization ends, inputs and parameters set (subclass hook)."""

    def advance(self, t: float, dt: float):
        """Integrate the state over [t, t + dt] (subclass hook)."""
        raise NotImplementedError

    def state(self) -> dict:
        """The integrated state {name: array}, checked for finiteness after every step (subclass hook)."""
        return {}

    def internal_state(self) -> dict:
        """Integrator state beyond the registered variables, JSON-able (subclass hook)."""
        return {}

    def restore_internal_state(self, state: dict):
        """Inverse of :meth:`internal_state` (subclass hook)."""

    # ------------------------------------------------------------------ helpers for subclasses
    def bind_kernels(self, context):
        """Use the compiled kernels (fmus.kernels) where they load: ``context()`` gives the kernels' context
        on this instance's arrays and the arrays made for it, or None (nothing compiled for this
        configuration).  Called by ``configure``.  Then do_step and a read of the outputs, in the plain case
        (parameters applied, no failure), are one compiled call each; where a kernel declines (kernels.c:
        a non-finite input, a path not compiled) the hooks run, which the kernels repeat operation for
        operation.  (The memoryview of the time and step keeps the context alive.)"""
        lib = kernels.library()
        found = context() if lib is not None else None
        self._kernel_step, self._kernel_outputs, self._kernel_io = \
            (None, None, None) if found is None else kernels.bind(lib, *found)

    def finite(self, name: str) -> np.ndarray:
        """The value of variable ``name``; ModelError naming the first non-finite element."""
        arr = self.v[name]
        # element by element in Python: numpy's reductions cost more on these few values (a configure checks
        # some thirty parameters, at every run of a sweep)
        if not all(map(math.isfinite, arr.ravel().tolist())):
            for elem, idx in self._vars_by_name[name].elements():
                if not math.isfinite(arr[idx]):
                    raise ModelError(f"{elem} = {float(arr[idx])!r} is not finite")
        return arr

    def checked(self, name: str, why: str = "") -> np.ndarray:
        """The value of ``name``; ModelError naming the first element that is not finite or breaks the
        bounds of its row (``why``: appended to the message)."""
        arr = self.finite(name)
        var = self._vars_by_name[name]
        if any(map(var.breaks, arr.ravel().tolist())):
            for elem, idx in var.elements():
                if var.breaks(arr[idx].item()):
                    raise ModelError(f"{elem} = {float(arr[idx])!r} must be {var.rule}{why}")
        return arr

    def geometry_array(self):
        """The array of the class's GEOMETRY with the h_wheel and skew_angle parameters (a fixed table has
        no skew_angle); ModelError naming a value it cannot take."""
        hw = self.checked("h_wheel")
        skew = math.degrees(float(self.checked("skew_angle"))) if "skew_angle" in self.v else None
        return self.GEOMETRY.array(hw.copy(), skew)

    # ------------------------------------------------------------------ FMI entry points
    # Each checks the FMI state machine first (fmus.lifecycle): under cmgsim's linux64 front an illegal call
    # never gets here, under pythonfmu's own binary this is the only gate.
    def _refuse(self, message: str):
        """Refuse a call or a value: logged at error level in the category lifecycle.REFUSED, which the front
        turns into fmi2Error with the instance as it was."""
        self.log(message, Fmi2Status.error, category=lifecycle.REFUSED)

    def _allowed(self, call: str) -> bool:
        """Whether the state allows the FMI function ``call``; if not, the call is refused, naming both."""
        if self._phase in lifecycle.ALLOWED[call]:
            return True
        failed = f" (the instance failed before: {self._failure})" if self._phase == "error" and self._failure else ""
        self._refuse(lifecycle.refusal(call, self._phase) + failed)
        return False

    def _guarded(self, what: str, fn, *args) -> bool:
        """Run fn; on a model error log it, poison the outputs with NaN, remember the failure and enter the
        error state.

        No exception may leave a pythonfmu 0.7 slave (see the module docstring).
        """
        if self._failure is not None:
            return False
        try:
            fn(*args)
            return True
        except Exception as exc:     # noqa: BLE001 -- an escaping exception corrupts the instance
            self._failure = f"{self.instance_name} ({type(self).__name__}), {what} at t = {self._time:g}: " \
                            f"{_reason(exc)}"
            self._phase = "error"
            self.log(self._failure, Fmi2Status.error)
            for var in self.INTERFACE:
                if var.causality == "output" and var.kind == "Real":
                    self.v[var.name][...] = np.nan
            return False

    def _configure_if_needed(self):
        if self._stale_params:
            self.configure()
            self._stale_params = False

    def _sync(self):
        """Bring the outputs up to date with the parameters, the inputs and the state."""
        if self._stale_outputs or self._stale_params:
            self._guarded("evaluating outputs", self._evaluate_outputs)

    def _evaluate_outputs(self):
        self._configure_if_needed()
        if self._stale_outputs:
            self.compute_outputs()
            self._stale_outputs = False

    def setup_experiment(self, start_time: float, stop_time=None, tolerance=None):
        if self._allowed("fmi2SetupExperiment"):
            self._time = float(start_time)

    def enter_initialization_mode(self):
        if self._allowed("fmi2EnterInitializationMode"):
            self._phase = "initialization mode"

    def exit_initialization_mode(self):
        """Initialization ends: the parameters are applied (a refused one fails this call, and the instance
        enters the error state) and the slave starts."""
        if not self._allowed("fmi2ExitInitializationMode"):
            return
        self._sync()
        self._guarded("exitInitializationMode", self.start)
        self._initialized = True
        self._stale_outputs = True
        if self._failure is None:
            self._phase = "step complete"

    def terminate(self):
        if self._allowed("fmi2Terminate"):
            self._phase = "terminated"

    def do_step(self, current_time: float, step_size: float) -> bool:
        """Step, then evaluate the outputs at the end of the step, so that a failure in either is reported
        by this call.  A step that fails returns False (fmi2Discard), the log says why, and the instance
        keeps the values it had at the start of the step, its last successful time (step failed)."""
        if self._phase != "step complete":
            return self._allowed("fmi2DoStep")
        step = self._kernel_step
        if step is not None and not self._stale_params and 0.0 < step_size < math.inf:
            io = self._kernel_io
            io[0], io[1] = current_time, step_size
            if step() == kernels.OK:
                self._time = current_time + step_size
                self._stale_outputs = False
                return True
        if not (math.isfinite(step_size) and step_size > 0):
            self._refuse(f"fmi2DoStep: the communication step size {step_size!r} must be positive and finite; the "
                         f"call is refused and changes nothing")
            return False
        before = self._snapshot()
        if self._guarded("do_step", self._step, current_time, step_size):
            return True
        failure = self._failure
        self._restore(before)
        self._failure, self._phase = failure, "step failed"
        return False

    def _step(self, t: float, dt: float):
        self._configure_if_needed()
        self.advance(t, dt)
        for name, value in self.state().items():
            # a sum of plain floats is cheap next to numpy's reductions on 4 elements; only a non-finite
            # element or an overflowing sum of finite ones makes it non-finite, and the second check decides
            if not math.isfinite(sum(np.ravel(value).tolist())) and not np.all(np.isfinite(value)):
                inputs = ", ".join(f"{v.name} = {self.v[v.name].tolist()}" for v in self.INTERFACE
                                   if v.causality == "input")
                raise ModelError(f"the state {name} became non-finite over [{t:g}, {t + dt:g}] s with {inputs}")
        self._time = t + dt
        self._stale_outputs = True
        self._evaluate_outputs()

    def _snapshot(self) -> tuple:
        """Everything a failed step or a refused state must not change, to put back (:meth:`_restore`)."""
        return (self._time, {kind: buffer.copy() for kind, buffer in self._buffer.items()},
                json.dumps(self.internal_state()), self._initialized, self._stale_params, self._stale_outputs,
                self._failure, self._phase)

    def _restore(self, snapshot: tuple):
        self._time, buffers, internal, self._initialized, stale_params, stale_outputs, self._failure, \
            self._phase = snapshot
        for kind, buffer in buffers.items():
            self._buffer[kind][:] = buffer
        self._stale_params = stale_params
        if not stale_params:
            self.configure()           # the parameters it had were accepted
        self.restore_internal_state(json.loads(internal))
        self._stale_outputs = stale_outputs

    # ------------------------------------------------------------------ get/set (pythonfmu's, made fast and safe)
    # pythonfmu's own get_real & co. look each reference up, check its type and call one getter per
    # scalar (tens of us per call for a dozen outputs), and raise TypeError on a reference of another
    # type -- which corrupts the instance (module docstring).  These read and write the arrays directly
    # and refuse a bad reference.
    def _call(self, vrs, kind: str, what: str):
        """(positions in the buffer, reads an output, sets a parameter, the first fixed parameter it sets or
        None, how to read them) of a get or set of these references, made once per list (a master passes
        the same lists at every step); None, the first bad reference refused, if one is of no variable of
        this type or is an output to be set."""
        key = tuple(vrs)
        calls = self._calls[what][kind]
        call = calls.get(key)
        if call is None:
            index = self._index[kind]
            for vr in key:
                if vr not in index or (what == "set" and vr in self._output_vrs):
                    self._bad_reference(what, kind, vr)
                    return None
            if len(calls) > 1000:      # a host that never passes the same list twice
                calls.clear()
            positions = tuple(index[vr] for vr in key)
            # a get reads a run of positions (one, or none) as one slice, others through an itemgetter
            start = positions[0] if positions else 0
            run = slice(start, start + len(positions))
            read = run if positions == tuple(range(run.start, run.stop)) else operator.itemgetter(*positions)
            fixed = next((self.vars[vr].name for vr in key if vr in self._fixed_vrs), None)
            call = calls[key] = (positions, not self._output_vrs.isdisjoint(key),
                                 fixed is not None or not self._tunable_vrs.isdisjoint(key), fixed, read)
        return call

    def _get(self, vrs, kind: str, bad):
        if self._phase not in _GETTABLE:
            self._allowed(f"fmi2Get{kind}")
            return [bad] * len(vrs)
        call = self._call(vrs, kind, "get")
        if call is None:
            return [bad] * len(vrs)
        _, outputs, _, _, read = call
        if outputs and (self._stale_outputs or self._stale_params):
            evaluate = self._kernel_outputs
            if evaluate is not None and not self._stale_params and self._failure is None:
                self._kernel_io[0] = self._time
                if evaluate() == kernels.OK:
                    self._stale_outputs = False
            if self._stale_outputs or self._stale_params:
                self._sync()
        view = self._views[kind]
        return view[read].tolist() if type(read) is slice else list(read(view))

    def _set(self, vrs, values, kind: str):
        if self._phase not in _SETTABLE:
            self._allowed(f"fmi2Set{kind}")
            return
        call = self._call(vrs, kind, "set")
        if call is None:
            return
        positions, _, parameters, fixed, _ = call
        if kind == "Real" and not all(map(math.isfinite, values)):
            bad = next(i for i, x in enumerate(values) if not math.isfinite(x))
            self._refuse(f"fmi2SetReal: {self.vars[vrs[bad]].name} = {values[bad]!r} is not finite; the call is "
                         f"refused, no value of it is set")
            return
        if parameters and self._initialized:
            if fixed is not None:
                self._refuse(f"fmi2Set{kind}: {fixed} is a fixed parameter: it can be set only before "
                             f"fmi2ExitInitializationMode; the call is refused, no value of it is set")
            else:
                self._tune(positions, values, kind)
            return
        view = self._views[kind]
        try:
            for i, x in zip(positions, values):
                view[i] = x
        except TypeError:      # not a float (an int from a Python caller): numpy converts
            self._buffer[kind][list(positions)] = values
        self._stale_outputs = True
        if parameters:
            self._stale_params = True

    def _tune(self, positions, values, kind: str):
        """Tunable parameters set between steps: applied at once (``configure``, which keeps the state), or, if
        the model refuses them, refused with every parameter as it was."""
        buffer = self._buffer[kind]
        old = buffer[list(positions)].copy()
        buffer[list(positions)] = values
        try:
            self.configure()
        except Exception as exc:     # noqa: BLE001 -- see _guarded
            buffer[list(positions)] = old
            self._guarded(f"set{kind}", self.configure)      # the values it had were accepted
            self._refuse(f"fmi2Set{kind}: {_reason(exc)}; the call is refused, the parameters keep their values")
            return
        self._stale_outputs = True

    def _bad_reference(self, what: str, kind: str, vr):
        var = self.vars.get(vr)
        why = ("no variable of this FMU" if var is None else
               f"{var.name} is an output and cannot be set" if what == "set" and vr in self._output_vrs else
               f"{var.name} is not of type {kind}")
        self._refuse(f"fmi2{what.capitalize()}{kind}: valueReference {vr}: {why}; the call is refused"
                     + (", no value of it is set" if what == "set" else ""))

    def get_real(self, vrs):
        return self._get(vrs, "Real", math.nan)

    def get_integer(self, vrs):
        return self._get(vrs, "Integer", 0)

    def get_boolean(self, vrs):
        return self._get(vrs, "Boolean", False)

    def set_real(self, vrs, values):
        self._set(vrs, values, "Real")

    def set_integer(self, vrs, values):
        self._set(vrs, values, "Integer")

    def set_boolean(self, vrs, values):
        self._set(vrs, values, "Boolean")

    # ------------------------------------------------------------------ state
    # A state is everything the instance holds, the FMI state machine's state with it; serialized, it is a
    # header line that says whose state it is (fmus.lifecycle: STATE_MAGIC, format, model, GUID, state,
    # length), then JSON (floats round-trip exactly).  A state that is not this FMU's, or not whole, is
    # refused with nothing changed.
    @property
    def built_guid(self) -> str:
        """The GUID the FMU was built with (lifecycle.GUID_FILE in its resources); "" for a slave made
        in-process."""
        if not hasattr(self, "_guid"):
            try:
                with open(f"{self.resources}/{lifecycle.GUID_FILE}", encoding="utf-8") as f:
                    self._guid = f.read().strip()
            except (OSError, TypeError):
                self._guid = ""
        return self._guid

    def _get_fmu_state(self) -> dict:
        if not self._allowed("fmi2GetFMUstate"):
            return {"refused": f"fmi2GetFMUstate was refused in state {self._phase}"}
        return {"model": type(self).__name__, "guid": self.built_guid, "phase": self._phase,
                "v": {k: a.tolist() for k, a in self.v.items()}, "time": self._time, "initialized": self._initialized,
                "stale_params": self._stale_params, "failure": self._failure, "internal": self.internal_state()}

    def _set_fmu_state(self, state: dict):
        if not self._allowed("fmi2SetFMUstate"):
            return
        why = self._foreign(state)
        if why:
            self._refuse(f"fmi2SetFMUstate: {why}; the call is refused and changes nothing")
            return
        before = self._snapshot()
        try:
            for k, value in state["v"].items():
                self.v[k][...] = np.asarray(value, dtype=self.v[k].dtype).reshape(self.v[k].shape)
            self._time, self._initialized, self._failure = state["time"], state["initialized"], state["failure"]
            self._stale_params, self._phase = state["stale_params"], state["phase"]
            if not self._stale_params:
                self.configure()
            self.restore_internal_state(state["internal"])
            self._stale_outputs = True
        except Exception as exc:     # noqa: BLE001 -- see _guarded
            self._restore(before)
            self._refuse(f"fmi2SetFMUstate: the state cannot be applied ({_reason(exc)}); the call is refused and "
                         f"changes nothing")

    def _foreign(self, state) -> str:
        """Why ``state`` is not a state of this FMU that can be applied as it is ("" if it is)."""
        if not isinstance(state, dict):
            return f"not an FMU state of this FMU ({type(state).__name__})"
        if "refused" in state:
            return state["refused"]
        missing = [k for k in ("model", "guid", "phase", "v", "time", "initialized", "stale_params", "failure",
                               "internal") if k not in state]
        if missing:
            return f"the state has no {', '.join(missing)}"
        if (state["model"], state["guid"]) != (type(self).__name__, self.built_guid):
            return (f"a state of {state['model']} (GUID {state['guid'] or 'none'}), not of this FMU, "
                    f"{type(self).__name__} (GUID {self.built_guid or 'none'})")
        if state["phase"] not in lifecycle.STATES or state["phase"] == "fatal":
            return f"its FMI state {state['phase']!r} is not one a state can be taken in"
        if not isinstance(state["time"], (int, float)) or not math.isfinite(state["time"]):
            return f"its time {state['time']!r} is not a finite number"
        values = state["v"]
        if not isinstance(values, dict):
            return "its variables are not a table"
        for var in self.INTERFACE:
            if var.name not in values:
                return f"it has no variable {var.name}"
            try:
                arr = np.asarray(values[var.name], dtype=self.v[var.name].dtype)
            except (TypeError, ValueError) as exc:
                return f"its {var.name} is not a value of type {var.kind} ({exc})"
            if arr.shape != self.v[var.name].shape:
                return f"its {var.name} has the shape {arr.shape}, this FMU's {self.v[var.name].shape}"
            if var.kind == "Real" and var.causality != "output" and not np.all(np.isfinite(arr)):
                return f"its {var.name} = {arr.tolist()} is not finite"
        extra = sorted(set(values) - set(self.v))
        return f"it has variables this FMU does not: {', '.join(extra)}" if extra else ""

    @staticmethod
    def _fmu_state_to_bytes(state: dict) -> bytes:
        if not isinstance(state, dict):      # never raise here (pythonfmu's fmi2Fatal): no state, no bytes
            return b""
        payload = json.dumps(state).encode("utf-8")
        header = (f"{lifecycle.STATE_MAGIC} {lifecycle.STATE_FORMAT} {state.get('model', '-')} {state.get('guid') or '-'}"
                  f" {lifecycle.STATES.index(state['phase']) if 'phase' in state else 0} {len(payload)}\n")
        return header.encode("utf-8") + payload

    @staticmethod
    def _fmu_state_from_bytes(data: bytes) -> dict:
        """The state in ``data`` (pythonfmu calls this on the class: no instance to log for), or
        {"refused": why not}, which fmi2SetFMUstate then refuses; never raises."""
        try:
            header, newline, payload = bytes(data).partition(b"\n")
            words = header.decode("utf-8", "replace").split()
            if not newline or len(words) != 6 or words[0] != lifecycle.STATE_MAGIC:
                return {"refused": f"the {len(data)} bytes are not a serialized state of a cmgsim FMU"}
            if words[1] != str(lifecycle.STATE_FORMAT):
                return {"refused": f"a serialized state of format version {words[1]}: this FMU reads version "
                                   f"{lifecycle.STATE_FORMAT}"}
            if words[5] != str(len(payload)):
                return {"refused": f"the serialized state is truncated or altered: its header gives {words[5]} bytes "
                                   f"of state, {len(payload)} follow it"}
            state = json.loads(payload.decode("utf-8"))
            return state if isinstance(state, dict) else {"refused": "the serialized state is not a table"}
        except Exception as exc:     # noqa: BLE001 -- an exception here is pythonfmu's fmi2Fatal
            return {"refused": f"the serialized state cannot be read ({_reason(exc)})"}

    # ------------------------------------------------------------------ modelDescription
    def to_xml(self, model_options: dict | None = None) -> Element:
        # pythonfmu reads the start values through get_*, which the FMI state machine allows only from
        # initialization mode on; the values read are the start values either way
        phase, self._phase = self._phase, "initialization mode"
        try:
            root = super().to_xml(model_options or {})
        finally:
            self._phase = phase
        root.set("version", _package_version())
        # optional in FMI 2.0, and the build's clock: equal sources build equal FMUs (orchestrator/build.py,
        # which also replaces pythonfmu's uuid1 GUID by one derived from the content)
        del root.attrib["generationDateAndTime"]
        cosim = root.find("CoSimulation")
        units = Element("UnitDefinitions")
        for name, exps in UNITS.items():
            u = SubElement(units, "Unit", name=name)
            SubElement(u, "BaseUnit", {k: str(v) for k, v in exps.items()})
        root.insert(list(root).index(cosim) + 1, units)
        tool = cmgsim_annotation(self.GEOMETRY, [v.name for v in self.INTERFACE if v.optional])
        if tool is not None:       # VendorAnnotations: after DefaultExperiment, before ModelVariables
            annotations = Element("VendorAnnotations")
            annotations.append(tool)
            root.insert(list(root).index(root.find("ModelVariables")), annotations)

        index_of, kind_of, base_of = {}, {}, {}
        for i, sv in enumerate(root.find("ModelVariables"), start=1):
            name = sv.get("name")
            base = name.split("[")[0]
            var = self._vars_by_name[base]
            index_of[name], base_of[name] = i, base
            typ = sv[0]
            if var.kind == "Real":
                typ.set("unit", var.unit)
            for attr, bound in (("min", var.low), ("max", var.high)):
                if bound is not None:
                    typ.set(attr, str(int(bound)) if var.kind == "Integer" else _number(bound))
            if var.causality == "parameter":
                sv.set("initial", "exact")
            elif var.causality == "output":
                sv.set("initial", "calculated")
                typ.attrib.pop("start", None)
            kind_of[name] = var.causality

        structure = root.find("ModelStructure")
        for child in list(structure):
            structure.remove(child)
        outputs = [n for n, c in kind_of.items() if c == "output"]
        inputs_of = {}
        for n in outputs:
            deps = self._vars_by_name[base_of[n]].depends
            inputs_of[n] = [index_of[m] for m, b in base_of.items() if b in deps]
        if outputs:
            out_el = SubElement(structure, "Outputs")
            init_el = SubElement(structure, "InitialUnknowns")
            for n in outputs:
                deps = " ".join(str(i) for i in inputs_of[n])
                kinds = " ".join("dependent" for _ in inputs_of[n])
                SubElement(out_el, "Unknown", index=str(index_of[n]), dependencies=deps, dependenciesKind=kinds)
                # Initial values depend on parameters as well as inputs: no dependency list (= all knowns).
                SubElement(init_el, "Unknown", index=str(index_of[n]))
        return root
