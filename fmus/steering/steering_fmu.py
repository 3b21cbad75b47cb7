"""SteeringLaw: gimbal rate commands from a torque request (thesis chapters IV-V), for the 4-CMG pyramid;
SteeringLaw_<key> steers the array of another geometry (`cmgsim build --array KEY`).

    gimbal_rate_cmd = law(J(gimbal_angle), torque_cmd, t), then scaled so that
                      |gimbal_rate_cmd|_2 <= rate_norm_max (direction kept)
    torque_out      = J(gimbal_angle) gimbal_rate_cmd      (what the command delivers)
    m               = sqrt(det(J J^T))                       (eq. 4.3)
    det_Je          = det of the law's extended Jacobian: [J; dG/dsigma] for
                      law 3 (eq. 4.12), [J; N^T] with unit N otherwise (eq. 5.3b, |det| = m)

Laws (parameter `law`): by their codes, listed with their sources in the table "Steering laws" and in
the `law` parameter's description; its min and max are the first and last codes (no gaps).  `law` is
an Integer, not an Enumeration (pythonfmu 0.7 has no Enumeration variable): a host gives the code
(fmpy: `--start-values law 8`).  Each law's parameters are in the variable table (units, bounds, the
laws that read each); they are tunable: set between steps, they apply from the next evaluation on.
A stateful law (DSEA) advances its memory once per communication step, with the inputs the step
started from; the memory is part of the FMU state.

Failed gimbals (input failed[i]) get a zero command and the law steers the
others.  With three working gimbals there is no null space: the pseudoinverse,
the extended Jacobian, the scaled null motion and the local gradient laws all
become the plain inverse J^-1 (det_Je = det J), SR and GSR stay regularized;
every internal singularity of the 3-CMG array is then unavoidable.

The outputs are direct feedthrough: they are computed from the inputs present
when they are read.  The flight software carries its own model of the hardware
(h_wheel, skew_angle), which may differ from the CmgArray's.  A law that cannot steer the array's
number of gimbals is refused, with the reason, when the parameters are applied.

Sign convention: torque_cmd and torque_out are CMG output torques (dh/dt); the
torque on the spacecraft is their negative.
"""

import numpy as np
from pythonfmu.default_experiment import DefaultExperiment

from cmgphysics import linalg
from cmgphysics.kinematics import DEFAULT_GEOMETRY
from cmgphysics.steering import LAWS, PARAMETERS, SteeringParams, law_refusal, resolve_law, steer
from fmus import kernels
from fmus.base import CmgSlave, ModelError, Var, geometry_parameters, geometry_text, geometry_variants

IN = ("torque_cmd", "gimbal_angle", "failed")
DEFAULTS = SteeringParams()
#: the FMU's default laws: the predictive law (9), which meets the steering benchmark's goal from every start
#: tried, on arrays with exactly one null direction, where it predicts; elsewhere DSEA (8, with its default
#: sda_sv_min = 0.05), the best of the laws that do not look ahead: law 9 refuses more null directions, and
#: without one it is only the SR inverse (docs/steering_benchmark.md).  The thesis's scenarios name their laws.
PREDICTING_LAW, OTHER_ARRAYS_LAW = 9, 8


def default_law(geometry) -> int:
    """The default law of the SteeringLaw FMU of a cmgphysics.kinematics.Geometry."""
    array = geometry.array(1.0)
    return PREDICTING_LAW if array.n == array.dim + 1 else OTHER_ARRAYS_LAW


def _parameter_var(par, n: int) -> Var:
    default = getattr(DEFAULTS, par.name)
    if par.per_gimbal:
        default = list(default) or [1.0] * n
    uses = "" if not par.laws else f" [{', '.join(par.laws)}]"
    return Var(par.name, "parameter", default, par.unit, par.description + uses, (n,) if par.per_gimbal else (),
               low=par.low, strict=par.strict, tunable=True)


def interface(geometry) -> tuple[Var, ...]:
    """The variables of the steering law of the array of a cmgphysics.kinematics.Geometry."""
    n = geometry.n
    return (
        Var("torque_cmd", "input", [0.0] * 3, "N.m", "requested CMG output torque dh/dt, body frame", (3,)),
        Var("gimbal_angle", "input", [0.0] * n, "rad", "measured gimbal angles", (n,)),
        Var("failed", "input", [False] * n, "1", "gimbal i has failed: steer with the others", (n,),
            kind="Boolean", optional=True),
        Var("gimbal_rate_cmd", "output", [0.0] * n, "rad/s", "commanded gimbal rates", (n,), depends=IN),
        Var("m", "output", 0.0, "(N.m.s)3", "manipulability sqrt(det(J J^T)) (eq. 4.3) of the working gimbals, "
            "in (N.m.s)^3; m / h_wheel^3 is the scale-free m_rel", depends=("gimbal_angle", "failed")),
        Var("det_Je", "output", 0.0, "1", "determinant of the law's extended Jacobian (eq. 4.12 or 5.3b)" + (
            "" if n <= 4 else f"; NaN where the law defines none: the {n} gimbals have {n - 3} null directions, "
            f"eq. 5.3b only one"), depends=IN),
        Var("torque_out", "output", [0.0] * 3, "N.m", "torque the command delivers, J gimbal_rate_cmd", (3,),
            depends=IN),
        Var("law", "parameter", default_law(geometry), "1", "steering law: " + ", ".join(
            f"{code} {law.name} ({law.reference})" for code, law in LAWS.items()), kind="Integer",
            low=min(LAWS), high=max(LAWS)),
        *(_parameter_var(par, n) for par in PARAMETERS),
        *geometry_parameters(geometry, " (model of the hardware)"),
    )


def _description(geometry) -> str:
    laws = ", ".join(law.name for law in LAWS.values())
    if geometry.key == DEFAULT_GEOMETRY.key:
        return f"CMG steering law ({laws})"
    return f"CMG steering law ({laws}) for the {geometry_text(geometry)}"


def _law_table(geometry) -> tuple:
    """The laws as the FMU's documentation lists them: code, name, source, the parameters each reads and
    whether it steers this array."""
    rows, default = [], default_law(geometry)
    for code, law in LAWS.items():
        reads = ", ".join(p.name for p in PARAMETERS if law.name in p.laws) or "-"
        limit = law.max_redundancy is not None and geometry.n - 3 > law.max_redundancy
        rows.append((str(code) + (" (default)" if code == default else ""), law.name, law.reference, reads,
                     f"no: {law.limit}" if limit else "yes"))
    return (("Steering laws", "The parameter law takes the code (an Integer; fmpy: --start-values law 8).",
             ("code", "name", "source", "parameters it reads", "steers this array"), tuple(rows)),)


class SteeringLaw(CmgSlave):
    GEOMETRY = DEFAULT_GEOMETRY
    description = _description(DEFAULT_GEOMETRY)
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=4.0, step_size=0.01)
    INTERFACE = interface(DEFAULT_GEOMETRY)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # a stateful law's memory, committed and made by the last evaluation, held where the compiled
        # kernels read and write it too (fmus.kernels.memory_buffer); _memory and _pending read it as dicts
        self._memories = kernels.memory_buffer(self.GEOMETRY.n)

    _memory = property(lambda self: kernels.read_memory(self._memories, 0),
                       lambda self, memory: kernels.write_memory(self._memories, 0, memory))
    _pending = property(lambda self: kernels.read_memory(self._memories, 1),
                        lambda self, memory: kernels.write_memory(self._memories, 1, memory))

    @classmethod
    def documentation_tables(cls) -> tuple:
        return _law_table(cls.GEOMETRY)

    def configure(self):
        code = int(self.v["law"])
        try:
            self.law = resolve_law(code)
        except ValueError as exc:
            raise ModelError(f"law = {code}: {exc}") from None
        values = {}
        for par in PARAMETERS:
            value = self.checked(par.name)
            values[par.name] = tuple(value.tolist()) if par.per_gimbal else float(value)
        self.array = self.geometry_array()
        refusal = law_refusal(self.law, self.array)
        if refusal:
            raise ModelError(f"law = {code}: {refusal}")
        self.params = SteeringParams(**values)
        if self.law.check is not None:
            try:
                self.law.check(self.params)
            except ValueError as exc:
                raise ModelError(f"law = {code}: {exc}") from None
        if not self._initialized:
            self._memory = self._pending = None
        self.bind_kernels(self._kernel_context)

    def _kernel_context(self):
        """The compiled kernels' context on this instance's arrays (fmus.kernels.SteerCtx) and the arrays made
        for it; None for a law kernels.c does not compile."""
        code = self.law.code
        if code not in kernels.COMPILED_LAWS:
            return None
        fields, keep = kernels.array_fields(self.array)
        law, made = kernels.law_struct(code, self.params, self.array)
        v, p = self.v, kernels.pointer
        return kernels.SteerCtx(law=law, torque_cmd=p(v["torque_cmd"]), angle=p(v["gimbal_angle"]),
                                failed=p(v["failed"]), rate_cmd=p(v["gimbal_rate_cmd"]), m=p(v["m"]),
                                det_je=p(v["det_Je"]), torque_out=p(v["torque_out"]), memory=p(self._memories),
                                **fields), keep + made

    def compute_outputs(self):
        failed = self.v["failed"]
        params = self.params
        if failed.any():
            working = ~failed
            array, sigma = self.array.subset(working), self.v["gimbal_angle"][working]
            params = params.replace(odsr_weights=tuple(np.asarray(params.odsr_weights)[working].tolist()))
        else:
            working, array, sigma = slice(None), self.array, self.v["gimbal_angle"]
        J = array.momentum_jacobian(sigma.tolist())[1]
        res = steer(self.law, array, sigma, self.v["torque_cmd"], self._time, params, J, self._memory)
        self._pending = res.memory
        cmd = self.v["gimbal_rate_cmd"]
        cmd[:] = 0.0
        cmd[working] = res.rate
        self.v["torque_out"][:] = linalg.matvec(J, res.rate.tolist())
        self.v["m"][...] = res.m
        self.v["det_Je"][...] = res.det_je

    def advance(self, t, dt):
        self._memory = self._pending     # the stateful law's update made with the step's inputs

    def internal_state(self):
        return {"memory": self._memory, "pending": self._pending}

    def restore_internal_state(self, state):
        self._memory, self._pending = state["memory"], state["pending"]


#: the slave of each geometry (CmgArray_roof6 ...), by key and by name (fmus.base.geometry_variants)
slave_for, __getattr__ = geometry_variants(SteeringLaw, interface, _description)
