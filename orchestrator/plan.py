"""`cmgsim plan`: the preferred gimbal angles for an open-loop request known in advance (issue 13).

The physics is cmgphysics.planning: the start's null manifold, candidates along it scored by the
benchmark's sampled loop and scores, the nearest that meets the goal.  This module maps a scenario
(or --torque, --law, --sigma0, --set) onto it; the command (orchestrator.cli) prints the result.
The array and the law are configured by the FMUs' own slave classes, created in Python (no FMU is
built or loaded), so a parameter means here what it means in a co-simulation.
"""
from __future__ import annotations

import math

from .errors import UserError


class PlanError(UserError):
    """A mistake in what was asked of `cmgsim plan`."""


def _flatten(params: dict) -> dict:
    """{instance.var[i]: value} from scenario-style {instance.var: list or scalar, instance.var[i]: value}."""
    out = {}
    for key, value in params.items():
        if isinstance(value, (list, tuple)) and "[" not in key:
            for i, v in enumerate(value, 1):
                out[f"{key}[{i}]"] = v
        else:
            out[key] = value
    return out


def _configured(slave_cls, params: dict, instance: str, where: str):
    """reference.configured_slave, its refusal a PlanError that says where the value came from."""
    from .reference import configured_slave
    try:
        return configured_slave(slave_cls, params, instance, "plan")
    except ValueError as exc:
        raise PlanError(f"{where}: {exc}") from None


def _array_parameters(array: dict, instances, n: int) -> dict:
    """[array] (or --set array.x) as the parameters of each instance that models the array; the wheels'
    total_momentum as n equal wheels."""
    from .scenario import ARRAY_PARAMETERS, TOTAL_MOMENTUM
    given = {(ARRAY_PARAMETERS[0] if k == TOTAL_MOMENTUM else k): ([v / n] * n if k == TOTAL_MOMENTUM else v)
             for k, v in array.items()}
    return {f"{inst}.{k}": v for inst in instances for k, v in given.items()}


def problem(args):
    """What `cmgsim plan` plans for, from its options (``args``: the parsed command line, or anything
    with its attributes scenario, torque, law, sigma0, deg, set and step): (array, law, params, torque
    (vector or function of t), sigma0, step, what was planned for, the CmgArray instance).

    PlanError names the option or the scenario's setting at fault.
    """
    import numpy as np

    from fmus.cmg_array.cmg_array_fmu import CmgArray
    from fmus.steering.steering_fmu import SteeringLaw

    from .reference import roles
    from .scenario import ARRAY, MAX_STEP, input_signal, load_scenario, parse_set
    from .wiring import named_value

    if args.scenario:
        scen = load_scenario(args.scenario)
        where = str(args.scenario)
        r = roles(scen.fmus)
        if "cmg" not in r or "steering" not in r:
            raise PlanError(f"{where}: plan needs a CmgArray and a SteeringLaw instance")
        if "spacecraft" in r:
            raise PlanError(f"{where}: a closed-loop scenario: its request depends on the motion, not known "
                            f"in advance; plan an open-loop request (--torque, or a scenario without Spacecraft)")
        cmg, st = r["cmg"], r["steering"]
        if scen.geometry not in (None, CmgArray.GEOMETRY.key) or any(
                scen.fmus[i] not in (CmgArray.__name__, SteeringLaw.__name__) for i in (cmg, st)):
            raise PlanError(f"{where}: plan is for the {CmgArray.GEOMETRY.name} of the built-in CmgArray and "
                            f"SteeringLaw; the scenario picks another array ([array] geometry or [fmus])")
        params = _array_parameters(scen.array, (cmg, st), CmgArray.GEOMETRY.n) | scen.parameters
        step = scen.step
        connected = {dst.split("[")[0] for _, dst, _ in scen.connections}
        for inst in (cmg, st):
            key = f"{inst}.failed"
            if key in scen.inputs and np.any(np.asarray(scen.inputs[key], dtype=object) != False):  # noqa: E712
                raise PlanError(f"{where}: {key}: plan is for the healthy array (no failed gimbals)")
    else:
        scen, where, cmg, st, params, step, connected = None, "command line", "cmg", "steering", {}, 0.01, set()
    for text in args.set:
        name, value = parse_set(text)
        inst, var = name.split(".", 1)
        params.update(_array_parameters({var: value}, (cmg, st), CmgArray.GEOMETRY.n) if inst == ARRAY
                      else {name: value})
    if args.law is not None:
        params[f"{st}.law"] = args.law
    if args.sigma0 is not None:
        n = CmgArray.GEOMETRY.n
        if len(args.sigma0) != n:
            raise PlanError(f"--sigma0 needs {n} gimbal angles for the {CmgArray.GEOMETRY.name}, "
                            f"got {len(args.sigma0)}")
        s0 = [math.radians(x) for x in args.sigma0] if args.deg else list(args.sigma0)
        params[f"{cmg}.gimbal_angle0"] = s0
    if args.step is not None:
        step = args.step
    if not (step > 0 and math.isfinite(step)) or step > MAX_STEP:
        raise PlanError(f"--step {step!r} must be positive and at most {MAX_STEP:g} s")
    flat = _flatten(params)
    models = {cmg: CmgArray.__name__, st: SteeringLaw.__name__}
    for key, value in flat.items():         # a law by name: its code, as in a co-simulation
        inst, name = key.split(".", 1)
        try:
            flat[key] = named_value(models[inst], name, value) if inst in models else value
        except ValueError as exc:
            given = "--law" if args.law is not None and key == f"{st}.law" else where
            raise PlanError(f"{given}: {exc}") from None
    hw = _configured(CmgArray, flat, cmg, where)
    law = _configured(SteeringLaw, flat, st, where)
    if not (np.allclose(hw.array.a, law.array.a) and np.allclose(hw.array.w, law.array.w)):
        raise PlanError(f"{where}: the steering law's model of the array ({st}.h_wheel, {st}.skew_angle) "
                        f"differs from the array ({cmg}); plan assumes they agree")
    if float(hw.v["gimbal_rate_max"]) < law.params.rate_norm_max:
        raise PlanError(f"{where}: {cmg}.gimbal_rate_max < {st}.rate_norm_max: the per-gimbal limit can bind, "
                        f"which the plan's model of the run leaves out")
    if float(hw.v["gimbal_bandwidth"]) != 0.0:
        raise PlanError(f"{where}: {cmg}.gimbal_bandwidth must be 0 (ideal rate tracking) for plan")

    if args.torque is not None:
        tau = np.asarray(args.torque, dtype=float)
        if not np.all(np.isfinite(tau)) or np.linalg.norm(tau) == 0:
            raise PlanError(f"--torque {' '.join(map(str, args.torque))}: the request must be finite and non-zero")
        torque, what = tau, f"torque ({', '.join(f'{x:g}' for x in tau)}) N.m"
    else:
        key = f"{st}.torque_cmd"
        if scen is None:
            raise PlanError("give a SCENARIO or --torque X Y Z (the request to plan for)")
        if key in connected:
            raise PlanError(f"{where}: {key} is connected (a closed loop); give the request with --torque")
        if key not in scen.inputs:
            raise PlanError(f"{where}: no [inputs] value for {key}; give the request with --torque")
        sigs = input_signal(scen, key, scen.inputs[key], 3)
        t0 = scen.start_time
        if all(s.time.size == 1 for s in sigs):
            torque = np.array([s.at(t0) for s in sigs])
            if np.linalg.norm(torque) == 0:
                raise PlanError(f"{where}: {key} is zero: nothing to plan for")
            what = f"torque ({', '.join(f'{x:g}' for x in torque)}) N.m"
        else:
            def torque(t, sigs=sigs, t0=t0):
                return np.array([s.at(t0 + t) for s in sigs])
            what = f"the request {key} of {where} (tabulated)"
    sigma0 = np.array(hw.v["gimbal_angle0"], dtype=float)
    return hw.array, law.law, law.params, torque, sigma0, step, what, cmg


def goal_text(sc) -> str:
    """Whether a start's Score meets the benchmark's goal, and by how much, in one line."""
    from cmgphysics.thresholds import GOAL_REACH, GOAL_T_ERR, GOAL_T_REACH, TORQUE_LOST
    err = sc.time_err_gt_to_reach
    if sc.t_reach is None:
        return (f"goal NOT met: {GOAL_REACH:.0%} of the envelope along the request not reached within "
                f"{GOAL_T_REACH:g} s (largest fraction before the torque was lost: "
                f"{sc.envelope_reached if sc.envelope_reached is not None else float('nan'):.3f}); "
                f"{err:.2f} s with error > {TORQUE_LOST:.0%}")
    verdict = "goal met" if sc.goal_met else "goal NOT met"
    why = "" if sc.goal_met else (f" (more than {GOAL_T_ERR:g} s)" if sc.t_reach <= GOAL_T_REACH else
                                  f" (later than {GOAL_T_REACH:g} s)")
    return (f"{verdict}: {GOAL_REACH:.0%} of the envelope at {sc.t_reach:.2f} s, {err:.2f} s with error > "
            f"{TORQUE_LOST:.0%} on the way{why}")
