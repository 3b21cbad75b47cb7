"""Property-based tests (hypothesis): random geometries, angles and requests; random FMU inputs."""
import json
import math
from collections import Counter

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from hypothesis import given, settings
from hypothesis import strategies as st

from cmgphysics import spacecraft as sc
from cmgphysics.kinematics import cmg_array, pyramid
from cmgphysics.steering import LAWS, PARAMETERS, SteeringParams, steer
from fmus.spacecraft.spacecraft_fmu import MAX_SUBSTEP

from support import Slave

angle = st.floats(-2 * np.pi, 2 * np.pi, allow_nan=False)


@st.composite
def geometries(draw):
    n = draw(st.integers(3, 6))
    phi = draw(st.lists(angle, min_size=n, max_size=n))
    theta = draw(st.lists(st.floats(0.05, np.pi - 0.05), min_size=n, max_size=n))
    h = draw(st.lists(st.floats(0.1, 10.0), min_size=n, max_size=n))
    return cmg_array(phi, theta, h)


def vectors(k, bound):
    return st.lists(st.floats(-bound, bound, allow_nan=False), min_size=k, max_size=k).map(np.array)


@settings(max_examples=150, deadline=None)
@given(data=st.data(), t=st.floats(0, 100), rmax=st.floats(0.1, 10.0))
def test_robust_laws_never_give_nan_and_every_law_keeps_the_rate_limit(data, t, rmax):
    arr = data.draw(geometries())
    sigma = data.draw(vectors(arr.n, 10.0))
    tau = data.draw(vectors(3, 1e3))
    params = SteeringParams(rate_norm_max=rmax)
    for code, law in LAWS.items():
        if law.max_redundancy is not None and arr.n - arr.dim > law.max_redundancy:
            with pytest.raises(ValueError, match="degree of redundancy"):
                steer(code, arr, sigma, tau, t, params)
            continue
        try:
            res = steer(code, arr, sigma, tau, t, params)
        except FloatingPointError:
            assert not law.robust, f"{law.name} must stay finite everywhere"
            continue
        assert np.all(np.isfinite(res.rate))
        assert np.linalg.norm(res.rate) <= rmax * (1 + 1e-12)


# ------------------------------------------------------------------ FMUs through fmpy

INPUTS = {
    "CmgArray": {"gimbal_rate_cmd": 4},
    "SteeringLaw": {"torque_cmd": 3, "gimbal_angle": 4},
    "Spacecraft": {"h_cmg": 3, "torque_cmg": 3},
}
#: input magnitudes drawn; up to 1e3 the physics of every FMU stays finite over any step drawn (gimbal
#: rates are clipped to 4 rad/s, the steering law's |tau|^3 fits a float, the body turns at most about
#: 350 rad/s), so no refusal is legitimate there; at 1e150 it overflows for some draws and not others
MAGNITUDES = (1.0, 1e3, 1e150)


class Fuzzed:
    """One live instance per model, replaced when it has (cleanly) refused to go on."""

    def __init__(self, path):
        self.path = path
        self.s = None

    def fresh(self):
        if self.s is not None:
            self.s.close()
        self.s = Slave(self.path)
        self.s.fmu.enterInitializationMode()
        self.s.fmu.exitInitializationMode()
        self.t = 0.0
        return self.s


@pytest.fixture(scope="module")
def live(fmu_paths):
    pool = {m: Fuzzed(p) for m, p in fmu_paths.items()}
    yield pool
    for f in pool.values():
        if f.s is not None:
            f.s.close()


def state_of(s) -> dict:
    """The instance's whole state, read through FMI (fmi2GetFMUstate, fmi2SerializeFMUstate): after the
    header line (fmus/lifecycle.py), the JSON of fmus/base.py's _get_fmu_state, {"v": {variable: value},
    "time": t, "internal": {...}} with the integrator's and the law's state beyond the variables
    (Spacecraft H, SteeringLaw memory)."""
    fmu_state = s.fmu.getFMUstate()
    try:
        return json.loads(bytes(s.fmu.serializeFMUstate(fmu_state)).partition(b"\n")[2].decode("utf-8"))
    finally:
        s.fmu.freeFMUstate(fmu_state)


def _cmg_array_step(v, internal, t, h, inputs):
    """CmgArray over [t, t + h], ideal rate tracking (the default): the clipped rate held."""
    assert v["gimbal_bandwidth"] == 0.0 and not any(v["failed"])
    lim = v["gimbal_rate_max"]
    rate = np.clip(inputs["gimbal_rate_cmd"], -lim, lim)
    arr = pyramid(np.array(v["h_wheel"]), np.rad2deg(v["skew_angle"]))
    sigma = np.array(v["gimbal_angle"]) + rate * h
    return [sigma, arr.momentum(sigma), arr.jacobian(sigma) @ rate]


def _steering_step(v, internal, t, h, inputs):
    """SteeringLaw's outputs at t + h for the new inputs, with the memory the step commits."""
    assert not any(v["failed"])
    arr = pyramid(np.array(v["h_wheel"]), np.rad2deg(v["skew_angle"]))
    params = SteeringParams(**{p.name: tuple(v[p.name]) if p.per_gimbal else v[p.name] for p in PARAMETERS})
    sigma = inputs["gimbal_angle"]
    res = steer(int(v["law"]), arr, sigma, inputs["torque_cmd"], t + h, params, memory=internal["pending"])
    return [res.rate, arr.jacobian(sigma) @ res.rate, res.m, res.det_je]


def _spacecraft_step(v, internal, t, h, inputs):
    """Spacecraft over [t, t + h] in RK4 substeps of at most MAX_SUBSTEP, then the law's outputs."""
    I = np.array(v["I"])
    I_inv = np.linalg.inv(I)
    substeps = max(1, math.ceil(h / MAX_SUBSTEP - 1e-9))
    q, H = sc.propagate_momentum(I_inv, v["q"], internal["H"], inputs["h_cmg"], inputs["torque_cmg"], h, substeps)
    w = I_inv @ (H - inputs["h_cmg"])
    qe = sc.error_quaternion(q, sc.normalize_quaternion(v["q_target"]))
    return [q, H, w, sc.control_torque(qe, w, v["k"], v["K"]), sc.lyapunov(qe, w, I, v["k"]),
            sc.principal_angle(qe)]


PHYSICS = {"CmgArray": _cmg_array_step, "SteeringLaw": _steering_step, "Spacecraft": _spacecraft_step}


def physics_fails(model, state, inputs, h) -> str:
    """Why the physics core cannot take this step from the instance's state before it ("" if it can):
    an arithmetic error or a non-finite state or output.  The slaves refuse exactly then (fmi2Discard,
    fmus/base.py): finite inputs and a positive step leave no other reason."""
    try:
        with np.errstate(all="ignore"):
            values = PHYSICS[model](state["v"], state["internal"], state["time"], h, inputs)
    except (ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
        return f"{type(exc).__name__}: {exc}"
    bad = [i for i, x in enumerate(values) if not np.all(np.isfinite(x))]
    return f"non-finite result(s) {bad} of {PHYSICS[model].__name__}" if bad else ""


@pytest.mark.parametrize("model", sorted(INPUTS))
def test_random_finite_inputs_never_crash_an_fmu(live, model):
    """Random finite inputs and steps into one live instance: the FMU either steps with finite outputs or
    refuses cleanly (fmi2Discard, the reason at error level), and it refuses exactly when the physics
    core, run here from the instance's state before the step, fails too; draws up to magnitude 1e3 are
    never refused."""
    f = live[model]
    seen = Counter()

    @settings(max_examples=60, deadline=None)
    @given(data=st.data(), h=st.floats(1e-4, 1.0))
    def one_step(data, h):
        s = f.s if f.s is not None else f.fresh()
        values, inputs, largest = {}, {}, 0.0
        for base, k in INPUTS[model].items():
            magnitude = data.draw(st.sampled_from(MAGNITUDES))
            largest = max(largest, magnitude)
            inputs[base] = data.draw(vectors(k, magnitude))
            values.update({f"{base}[{i}]": float(x) for i, x in enumerate(inputs[base], start=1)})
        why = physics_fails(model, state_of(s), inputs, h)
        s.set(values)
        try:
            s.fmu.doStep(f.t, h)
        except FMICallException as exc:
            log, t = list(s.log), f.t
            f.fresh()              # before anything fails: the next example (hypothesis shrinks) needs a live one
            # a clean refusal: fmi2Discard with the reason at error level, never a crash
            assert exc.status == 2 and any(status == 3 for status, _ in log), log
            # and a legitimate one
            assert largest > 1e3 and why, f"{model} refused {values} over h = {h} at t = {t}, which the " \
                f"physics steps: {log[-1]}"
            seen["refused"] += 1
            return
        f.t += h
        out = s.outputs()
        assert np.all(np.isfinite(out)), (values, out)
        assert not why, f"{model} took a step the physics cannot ({why}) with {values}"
        if model == "SteeringLaw":
            assert np.linalg.norm(out[:4]) <= 4.0 * (1 + 1e-12)
        seen[f"accepted at magnitude {largest:g}"] += 1

    one_step()
    assert seen["accepted at magnitude 1"] > 0, seen
