"""The monolithic reference of a scenario, built from the parameters the FMUs actually applied.

The physics objects come from the slave classes themselves (created directly in
Python, no FMU): the same ``configure`` that the FMUs run maps parameters to
geometry, law and spacecraft, so the mapping exists once.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from cmgphysics import spacecraft as sc
from cmgphysics.simulate import Trajectory, simulate_closed_loop, simulate_open_loop

#: RK4 step of the reference runs, s: open loop (rates up to 4 rad/s near singularities) and closed loop
DT_OPEN_LOOP = 1e-3
DT_CLOSED_LOOP = 5e-3

#: connections the monolithic model assumes (source -> destination, by model role)
STANDARD_WIRING = {
    ("steering", "gimbal_rate_cmd"): ("cmg", "gimbal_rate_cmd"),
    ("cmg", "gimbal_angle"): ("steering", "gimbal_angle"),
}
SPACECRAFT_WIRING = {
    ("spacecraft", "torque_cmd"): ("steering", "torque_cmd"),
    ("cmg", "h"): ("spacecraft", "h_cmg"),
    ("cmg", "torque"): ("spacecraft", "torque_cmg"),
}
ROLES = {"CmgArray": "cmg", "SteeringLaw": "steering", "Spacecraft": "spacecraft"}


def base_model(model: str) -> str:
    """The built-in model a model name is of, whatever the geometry it was built for (CmgArray_roof6:
    CmgArray; fmus.base.split_model_name); other names as they are."""
    from fmus.base import split_model_name
    return split_model_name(model)[0]


def roles(models: dict[str, str]) -> dict[str, str]:
    """{role: instance name} from {instance: model name}, for the first instance of each of our models
    (of any geometry: base_model)."""
    out = {}
    for name, model in models.items():
        role = ROLES.get(base_model(model))
        if role and role not in out:
            out[role] = name
    return out


def configured_slave(slave_cls, params: dict, instance: str, tag: str = "reference"):
    """A slave of slave_cls, created in-process (no FMI), with the parameters of ``instance`` in
    ``params`` ({instance.variable[i]: value}) applied and configured.

    ValueError naming the parameter at fault: not a parameter of the model, no such element, a value
    that is not a finite number, or the model's own refusal (ModelError) when it configures.
    """
    import numpy as np
    slave = slave_cls(instance_name=f"{instance}-{tag}")
    for key, value in params.items():
        inst, name = key.split(".", 1)
        if inst != instance:
            continue
        base = name.split("[")[0]
        var = slave._vars_by_name.get(base)
        if var is None or var.causality != "parameter":
            raise ValueError(f"{key} is not a parameter of {slave_cls.__name__}")
        idx = dict(var.elements()).get(name)
        if idx is None:
            raise ValueError(f"{key}: {slave_cls.__name__}.{base} has elements "
                             f"{', '.join(e for e, _ in var.elements())}")
        try:
            slave.v[base][idx] = value
        except (TypeError, ValueError):
            raise ValueError(f"{key} = {value!r} is not a number") from None
        if not np.all(np.isfinite(np.asarray(slave.v[base], dtype=float))):
            raise ValueError(f"{key} = {value!r} is not finite")
    try:
        slave.configure()
    except ValueError as exc:       # fmus.base.ModelError: names the variable and value
        raise ValueError(f"{instance}.{exc}") from None
    return slave


def slave_class(default, model: str):
    """The slave class of a model: ``default`` (CmgArray, SteeringLaw) or its variant for the geometry the
    model's name carries (fmus.base.split_model_name; CmgArray_roof6)."""
    import importlib

    from fmus.base import split_model_name
    geometry = split_model_name(model)[1]
    if geometry is None:
        return default
    return importlib.import_module(default.__module__).slave_for(geometry.key)


def slave_classes() -> dict:
    """{model name: the slave class of cmgsim's FMU of that name} (created in-process, no FMU); a
    geometry's variant (CmgArray_roof6) is its base model's, through slave_class."""
    from fmus.cmg_array.cmg_array_fmu import CmgArray
    from fmus.spacecraft.spacecraft_fmu import Spacecraft
    from fmus.steering.steering_fmu import SteeringLaw
    return {"CmgArray": CmgArray, "SteeringLaw": SteeringLaw, "Spacecraft": Spacecraft}


def given_parameters(wiring) -> dict:
    """Every parameter of the instances of cmgsim's models, as the reference applies them without an
    FMU: the model's defaults with the scenario's values and the overrides of ``wiring`` (an
    orchestrator.wiring.Wiring) on top, {instance.variable[i]: value} like CoSimulation.applied.

    ValueError naming the parameter at fault (see configured_slave)."""
    given = {f"{i}.{n}": v for (i, n), v in wiring.params.items()}
    classes = slave_classes()
    out = {}
    for name, model in wiring.models.items():
        if base_model(model) not in classes:
            continue
        slave = configured_slave(slave_class(classes[base_model(model)], model), given, name)
        for var in slave._vars_by_name.values():
            if var.causality != "parameter":
                continue
            cast = {"Integer": int, "Boolean": bool}.get(var.kind, float)
            for elem, idx in var.elements():
                out[f"{name}.{elem}"] = cast(slave.v[var.name][idx])
    return out


def reference_step(step: float, dt: float | None, closed_loop: bool) -> float:
    """The RK4 step of the reference of a scenario with communication step ``step``: ``dt`` (None: the
    largest step up to DT_OPEN_LOOP or DT_CLOSED_LOOP) dividing ``step``, so that the reference is
    recorded at the communication points.  ValueError if ``dt`` does not divide ``step``."""
    if dt is None:
        dt_max = DT_CLOSED_LOOP if closed_loop else DT_OPEN_LOOP
        return step / math.ceil(step / dt_max - 1e-9)
    per = round(step / dt)
    if not (dt > 0 and per >= 1 and abs(per * dt - step) <= 1e-9 * step):
        raise ValueError(f"the RK4 step (--dt) {dt!r} s does not divide the communication step {step!r} s")
    return step / per


def compiled_reference(fmu: Path):
    """The compiled loops of the reference (fmus.kernels.ReferenceKernels) from the kernels a built FMU
    ships (or those ``CMGSIM_KERNELS`` names; orchestrator.fmi.shipped_kernels), loaded into this process;
    None where the Python loops run: CMGSIM_KERNELS=python, not linux64, an FMU without them or with
    kernels laid out otherwise."""
    from fmus import kernels

    from .fmi import shipped_kernels
    lib = shipped_kernels(fmu)
    return None if lib is None else kernels.ReferenceKernels(lib)


def reference_run(sim, dt: float | None = None) -> tuple[Trajectory | None, str]:
    """(trajectory at the communication points, "") or (None, why the scenario has no monolithic
    reference); ``dt``: the RK4 step (see reference_step)."""
    classes = slave_classes()
    CmgArray, SteeringLaw, Spacecraft = (classes[m] for m in ("CmgArray", "SteeringLaw", "Spacecraft"))
    r = roles(sim.models)
    if "cmg" not in r or "steering" not in r:
        return None, "the scenario has no CmgArray and SteeringLaw pair"
    wiring = {**STANDARD_WIRING, **(SPACECRAFT_WIRING if "spacecraft" in r else {})}
    for (src_role, src), (dst_role, dst) in wiring.items():
        dst_inst, src_inst = sim.instances[r[dst_role]], r[src_role]
        for n in dst_inst.expand(dst):
            if sim.links.get((dst_inst.name, n)) != (src_inst, src + n[len(dst):]):
                return None, f"{r[dst_role]}.{n} is not wired as the monolithic model assumes"
    for role in ("cmg", "steering"):
        for n in sim.instances[r[role]].expand("failed"):
            sig = sim.signals.get((r[role], n))
            if sig is None or np.any(sig.values != 0):
                return None, "gimbal failures are not part of the monolithic reference"
    cmg = configured_slave(slave_class(CmgArray, sim.models[r["cmg"]]), sim.applied, r["cmg"])
    steering = configured_slave(slave_class(SteeringLaw, sim.models[r["steering"]]), sim.applied, r["steering"])
    if not (cmg.array.n == steering.array.n and np.allclose(cmg.array.a, steering.array.a)
            and np.allclose(cmg.array.b, steering.array.b) and np.allclose(cmg.array.w, steering.array.w)):
        return None, "the steering law's model of the array differs from the array"
    if float(cmg.v["gimbal_bandwidth"]) != 0.0:
        return None, "the reference assumes ideal rate tracking (gimbal_bandwidth = 0)"
    if float(cmg.v["gimbal_rate_max"]) < steering.params.rate_norm_max:
        return None, "the per-gimbal limit gimbal_rate_max can bind; the reference has only the norm limit"
    sigma0 = cmg.v["gimbal_angle0"].copy()
    compiled = compiled_reference(sim.instances[r["cmg"]].path)
    t_end = sim.scen.stop_time - sim.scen.start_time
    dt = reference_step(sim.scen.step, dt, "spacecraft" in r)
    every = int(round(sim.scen.step / dt))
    if "spacecraft" in r:
        body = configured_slave(Spacecraft, sim.applied, r["spacecraft"])
        drive, why = _spacecraft_inputs(sim, r["spacecraft"], body)
        if drive is None:
            return None, why
        traj = simulate_closed_loop(cmg.array, steering.law, body.body, body.q0, body.omega0, t_end,
                                    dt, sigma0, steering.params, record_every=every, compiled=compiled, **drive)
    else:
        st = r["steering"]
        sigs = [sim.signals.get((st, f"torque_cmd[{i}]")) for i in (1, 2, 3)]
        if None in sigs:
            return None, f"{st}.torque_cmd comes from another FMU, which the monolithic model does not have"
        t0 = sim.scen.start_time

        class Torque:
            """The request at t, and (``at_times``) at many times in one call, as simulate_open_loop may ask."""

            def __call__(self, t):
                return np.array([s.at(t0 + t) for s in sigs])

            def at_times(self, times):
                return np.column_stack([s.at_times(t0 + np.asarray(times)) for s in sigs])
        torque = Torque()
        traj = simulate_open_loop(cmg.array, steering.law, torque, t_end, dt, sigma0, steering.params,
                                  record_every=every, compiled=compiled)
    traj.t = traj.t + sim.scen.start_time
    return traj, ""


#: the Spacecraft inputs the monolithic model takes as given signals (from [inputs]), by keyword of
#: simulate_closed_loop
SPACECRAFT_SIGNALS = ("torque_ext", "q_target_cmd", "omega_target")


def _spacecraft_inputs(sim, craft: str, body) -> tuple[dict | None, str]:
    """simulate_closed_loop's torque_ext and target from the Spacecraft's unconnected inputs (None where
    they are left at zero), or (None, why) when another FMU drives one of them."""
    inst, t0 = sim.instances[craft], sim.scen.start_time
    sigs = {}
    for base in SPACECRAFT_SIGNALS:
        names = inst.expand(base)
        if any((craft, n) in sim.links for n in names):
            return None, f"{craft}.{base} is driven by another FMU; the monolithic reference takes it only from [inputs]"
        sigs[base] = [sim.signals[(craft, n)] for n in names]

    def given(base):
        return any(np.any(s.values != 0) for s in sigs[base])

    def now(base):
        return lambda t: np.array([s.at(t0 + t) for s in sigs[base]])
    drive = {}
    if given("torque_ext"):
        drive["torque_ext"] = now("torque_ext")
    if given("q_target_cmd") or given("omega_target"):
        q_cmd, w_t = now("q_target_cmd"), now("omega_target")

        def target(t):        # the slave's own rule of which input or parameter is the target
            body.v["q_target_cmd"][:], body.v["omega_target"][:] = q_cmd(t), w_t(t)
            return body.target()
        drive["target"] = target
    return drive, ""


def compare(traj: Trajectory, t: np.ndarray, sigma: np.ndarray, q: np.ndarray | None) -> dict:
    """Co-simulation error against the reference: gimbal angles over time, final attitude."""
    ref_sigma = np.column_stack([np.interp(t, traj.t, traj.sigma[:, i]) for i in range(traj.sigma.shape[1])])
    out = {"gimbal_angle_max_rad": float(np.max(np.abs(sigma - ref_sigma)))}
    if q is not None and "q" in traj.extra:
        qe = sc.quat_multiply(sc.quat_conjugate(traj.extra["q"][-1]), q[-1])
        out["final_attitude_rad"] = sc.principal_angle(qe)
    return out
