"""The slave classes directly, in this process (no FMU build, no fmpy), as pythonfmu's own tests do:
create the Fmi2Slave subclass with ``instance_name=...``, call the setters, enter and exit
initialization, do_step and the getters, and compare the outputs with the physics core computed
independently.  The parameters are applied by orchestrator.reference.configured_slave, the same
mechanism the monolithic reference and the planner use; inputs go through the FMI setters.
"""
import math

import numpy as np
import pytest
from pythonfmu import Boolean, Integer, Real
from pythonfmu.enums import Fmi2Status

from cmgphysics import spacecraft as sc
from cmgphysics.kinematics import pyramid
from cmgphysics.steering import LAWS, PARAMETERS, SteeringParams, steer
from fmus.cmg_array.cmg_array_fmu import CmgArray
from fmus.spacecraft.spacecraft_fmu import MAX_SUBSTEP, Spacecraft
from fmus.steering.steering_fmu import SteeringLaw
from orchestrator.reference import configured_slave

SKEW_DEG = 50.0                           # not the default 54.74: the skew_angle parameter must count
H_WHEEL = [1.0, 1.5, 0.8, 1.2]            # unequal wheels: each h_wheel[i] must count


def params(instance, **values):
    """{instance.name[i]: value} as configured_slave takes it, from {name: scalar, list or matrix}."""
    out = {}
    for name, value in values.items():
        arr = np.asarray(value, dtype=float)
        if arr.ndim == 0:
            out[f"{instance}.{name}"] = float(arr)
        else:
            for idx in np.ndindex(*arr.shape):
                out[f"{instance}.{name}[{','.join(str(i + 1) for i in idx)}]"] = float(arr[idx])
    return out


class Driven:
    """A slave called through its FMI entry points, by value reference, as an FMI host would."""

    def __init__(self, slave):
        self.slave = slave
        self.var = {v.name: v for v in type(slave).INTERFACE}
        self.vr = {sv.name: vr for vr, sv in slave.vars.items()}
        self.kind = {sv.name: type(sv) for sv in slave.vars.values()}
        slave.setup_experiment(0.0, None, None)
        slave.enter_initialization_mode()

    def refs(self, name):
        return [(self.vr[elem], idx) for elem, idx in self.var[name].elements()]

    def set(self, **values):
        for name, value in values.items():
            arr = np.asarray(value)
            for vr, idx in self.refs(name):
                kind = self.kind[self.slave.vars[vr].name]
                if kind is Real:
                    self.slave.set_real([vr], [float(arr[idx])])
                elif kind is Integer:
                    self.slave.set_integer([vr], [int(arr[idx])])
                else:
                    assert kind is Boolean
                    self.slave.set_boolean([vr], [bool(arr[idx])])

    def get(self, name):
        var = self.var[name]
        vrs = [vr for vr, _ in self.refs(name)]
        got = {"Real": self.slave.get_real, "Integer": self.slave.get_integer,
               "Boolean": self.slave.get_boolean}[var.kind](vrs)
        return np.array(got).reshape(var.shape)

    def initialize(self):
        self.slave.exit_initialization_mode()

    def step(self, t, h):
        assert self.slave.do_step(t, h), self.errors()

    def errors(self):
        return [m.msg for m in self.slave.log_queue if m.status == Fmi2Status.error]


# ------------------------------------------------------------------ CmgArray

def cmg(**values):
    return Driven(configured_slave(CmgArray, params("cmg", **values), "cmg", "test"))


def test_cmg_array_integrates_a_constant_rate_and_reports_the_pyramids_momentum_and_torque():
    sigma0 = np.array([0.1, -0.4, 0.7, 2.0])
    rate = np.array([0.3, -0.2, 0.1, 0.25])
    s = cmg(h_wheel=H_WHEEL, skew_angle=math.radians(SKEW_DEG), gimbal_angle0=sigma0)
    s.set(gimbal_rate_cmd=rate)
    s.initialize()
    arr = pyramid(np.array(H_WHEEL), SKEW_DEG)
    np.testing.assert_array_equal(s.get("gimbal_angle"), sigma0)
    h = 0.05
    for k in range(1, 5):
        s.step((k - 1) * h, h)
        sigma = sigma0 + rate * k * h
        np.testing.assert_allclose(s.get("gimbal_angle"), sigma, rtol=0, atol=1e-14)
        np.testing.assert_allclose(s.get("gimbal_rate"), rate, rtol=0, atol=0)
        np.testing.assert_allclose(s.get("h"), arr.momentum(sigma), rtol=0, atol=1e-13)
        np.testing.assert_allclose(s.get("torque"), arr.jacobian(sigma) @ rate, rtol=0, atol=1e-13)


def test_cmg_array_clips_each_rate_holds_a_failed_gimbal_and_follows_the_first_order_loop():
    b, lim, h = 20.0, 0.5, 0.01
    cmd = np.array([2.0, -0.2, -3.0, 0.4])
    s = cmg(gimbal_rate_max=lim, gimbal_bandwidth=b)
    s.set(gimbal_rate_cmd=cmd, failed=[False, False, False, True])
    s.initialize()
    clipped = np.array([lim, -0.2, -lim, 0.0])        # limited, and zero for the failed gimbal 4
    for k in range(1, 11):
        s.step((k - 1) * h, h)
        t = k * h
        np.testing.assert_allclose(s.get("gimbal_rate"), clipped * (1 - np.exp(-b * t)), rtol=0, atol=1e-14)
        np.testing.assert_allclose(s.get("gimbal_angle"), clipped * (t - (1 - np.exp(-b * t)) / b),
                                   rtol=0, atol=1e-14)
    sigma = s.get("gimbal_angle")
    np.testing.assert_allclose(s.get("torque"), pyramid(1.0).jacobian(sigma) @ s.get("gimbal_rate"),
                               rtol=0, atol=1e-14)


# ------------------------------------------------------------------ SteeringLaw

def _changed(par):
    """A value of a law parameter other than its default, inside its bounds."""
    if par.per_gimbal:
        return [1.0, 0.5, 2.0, 1.5]
    default = getattr(SteeringParams(), par.name)
    return 1.3 * default if default != 0 else 0.2


#: every law parameter off its default (the FMU must pass each one on), rate_norm_max low enough to bind
CHANGED = {par.name: _changed(par) for par in PARAMETERS} | {"rate_norm_max": 0.2}


@pytest.mark.parametrize("changed", [False, True], ids=["defaults", "every-parameter-changed"])
@pytest.mark.parametrize("code", sorted(LAWS))
def test_steering_commands_what_the_physics_cores_law_does(code, changed):
    """Before and after a step, with the inputs changed in between: the command is steer(...) for the
    same law, geometry, parameters, time and (DSEA) the memory the step committed."""
    extra = CHANGED if changed else {}
    s = Driven(configured_slave(SteeringLaw, params("steering", law=code, h_wheel=H_WHEEL,
                                                    skew_angle=math.radians(SKEW_DEG), **extra),
                                "steering", "test"))
    pars = SteeringParams(**{k: tuple(v) if isinstance(v, list) else v for k, v in extra.items()})
    if changed:        # each parameter reaches the law (not all of them change the rates at these inputs)
        assert s.slave.params == pars
    arr = pyramid(np.array(H_WHEEL), SKEW_DEG)
    sigma1, tau1 = np.array([0.4, -0.9, 1.3, 0.2]), np.array([0.3, -0.2, 0.25])
    sigma2, tau2 = np.array([0.45, -0.8, 1.2, 0.3]), np.array([-0.6, 0.1, 0.4])
    s.set(gimbal_angle=sigma1, torque_cmd=tau1)
    s.initialize()
    first = steer(code, arr, sigma1, tau1, 0.0, pars)
    h = 0.1
    checks = [(first, sigma1)]
    got = [(s.get("gimbal_rate_cmd"), s.get("torque_out"), s.get("m"), s.get("det_Je"))]
    s.step(0.0, h)
    s.set(gimbal_angle=sigma2, torque_cmd=tau2)
    checks.append((steer(code, arr, sigma2, tau2, h, pars, memory=first.memory), sigma2))
    got.append((s.get("gimbal_rate_cmd"), s.get("torque_out"), s.get("m"), s.get("det_Je")))
    for (res, sigma), (rate, torque, m, det_je) in zip(checks, got):
        np.testing.assert_allclose(rate, res.rate, rtol=0, atol=1e-12)
        np.testing.assert_allclose(torque, arr.jacobian(sigma) @ res.rate, rtol=0, atol=1e-12)
        assert m == pytest.approx(res.m, rel=1e-12) and det_je == pytest.approx(res.det_je, rel=1e-9, abs=1e-12)
    if changed:                          # the limit took part, and the slave applied the same one
        assert all(res.limited for res, _ in checks)
        assert all(np.linalg.norm(rate) == pytest.approx(0.2, rel=1e-12) for rate, *_ in got)


def test_steering_carries_dseas_memory_over_a_step():
    """Inputs where DSEA's remembered signs decide the rates (test_fmus has the same case through
    fmpy): the command after the step is the physics core's with the memory of the step's inputs."""
    sigma, tau1, tau2 = [-1.781, 2.7, 1.932, 0.477], [-1.377, -0.355, -0.531], [-1.666, -1.286, -0.873]
    arr = pyramid(1.0)
    kept = steer(8, arr, sigma, tau2, 0.01, memory=steer(8, arr, sigma, tau1, 0.0).memory)
    assert np.abs(kept.rate - steer(8, arr, sigma, tau2, 0.01).rate).max() > 1.0     # the memory matters
    s = Driven(configured_slave(SteeringLaw, params("steering", law=8), "steering", "test"))
    s.set(gimbal_angle=sigma, torque_cmd=tau1)
    s.initialize()
    s.step(0.0, 0.01)
    s.set(torque_cmd=tau2)
    np.testing.assert_allclose(s.get("gimbal_rate_cmd"), kept.rate, rtol=0, atol=1e-12)


@pytest.mark.parametrize("code", sorted(LAWS))
def test_steering_with_a_failed_gimbal_steers_the_other_three(code):
    s = Driven(configured_slave(SteeringLaw, params("steering", law=code), "steering", "test"))
    sigma, tau = np.array([0.4, -0.9, 1.3, 0.2]), np.array([0.3, -0.2, 0.25])
    s.set(gimbal_angle=sigma, torque_cmd=tau, failed=[False, True, False, False])
    s.initialize()
    keep = np.array([True, False, True, True])
    res = steer(code, pyramid(1.0).subset(keep), sigma[keep], tau, 0.0)
    rate = s.get("gimbal_rate_cmd")
    assert rate[1] == 0.0
    np.testing.assert_allclose(rate[keep], res.rate, rtol=0, atol=1e-12)


# ------------------------------------------------------------------ Spacecraft

I_BODY = np.array([[15.0, 0.4, -0.3], [0.4, 12.0, 0.2], [-0.3, 0.2, 10.0]])
Q0 = np.array([0.9, 0.3, -0.2, 0.1])            # not unit: the slave normalizes it
Q_TARGET = np.array([1.0, 0.0, 0.2, 0.0])
OMEGA0 = np.array([0.1, -0.05, 0.2])
GAINS = dict(k=1.5, K=[6.0, 5.0, 4.0])


def spacecraft():
    return Driven(configured_slave(Spacecraft, params("spacecraft", I=I_BODY, q0=Q0, q_target=Q_TARGET,
                                                      omega0=OMEGA0, **GAINS), "spacecraft", "test"))


def lyapunov_outputs(q, w):
    qe = sc.error_quaternion(q, sc.normalize_quaternion(Q_TARGET))
    return (sc.control_torque(qe, w, GAINS["k"], GAINS["K"]), sc.lyapunov(qe, w, I_BODY, GAINS["k"]),
            sc.principal_angle(qe))


@pytest.mark.parametrize("dt", [0.1, 0.01])
def test_spacecraft_driven_by_torque_alone_turns_only_by_a_step_size_artefact(dt):
    """torque_cmg connected and h_cmg left at 0 (what the interface description warns of): H stays 0, so
    the rate is 0 at every communication point, and within a step the body turns by the ramp's
    I^-1 torque dt^2 / 2 only: over T = 10 s that is T dt / 2 |I^-1 torque| (0.05 or 0.005 rad here),
    proportional to the step, where the same torque on the body would turn it by T^2 / 2 |I^-1 torque|
    (about 5 rad)."""
    torque = np.array([1.0, 0.0, 0.0])
    s = Driven(configured_slave(Spacecraft, params("spacecraft", I=np.diag([10.0, 12.0, 15.0]), **GAINS),
                                "spacecraft", "test"))
    s.set(h_cmg=np.zeros(3), torque_cmg=torque)
    s.initialize()
    steps = round(10.0 / dt)
    for k in range(steps):
        s.step(k * dt, dt)
        assert np.all(s.get("omega") == 0.0)
    angle = 2 * math.acos(min(1.0, abs(float(s.get("q")[0]))))
    assert angle == pytest.approx(10.0 * dt / 2 / 10.0, rel=1e-6)
    assert angle < 1e-2 * (10.0 ** 2 / 2 / 10.0)


def test_spacecraft_steps_as_the_physics_cores_propagation():
    """Three steps with the CMG momentum ramping under a constant torque: the attitude and rate are
    cmgphysics.spacecraft.propagate's with the slave's substeps (to rounding), and eqs. 6.1/6.3b
    integrated here in rate form with a fine RK4 step (to its accuracy); the law's outputs follow."""
    h_cmg, torque = np.array([0.3, -0.1, 0.2]), np.array([0.05, 0.02, -0.04])
    s = spacecraft()
    s.set(h_cmg=h_cmg, torque_cmg=torque)
    s.initialize()
    q, w = sc.normalize_quaternion(Q0), OMEGA0.copy()
    np.testing.assert_allclose(s.get("q"), q, rtol=0, atol=1e-15)
    np.testing.assert_allclose(s.get("omega"), w, rtol=0, atol=1e-15)
    I_inv = np.linalg.inv(I_BODY)
    dt = 0.1
    substeps = math.ceil(dt / MAX_SUBSTEP - 1e-9)
    y = np.concatenate((q, w))
    fine = 1e-3
    for k in range(3):
        t0 = k * dt
        h0 = h_cmg + torque * t0
        s.step(t0, dt)
        s.set(h_cmg=h0 + torque * dt)         # the array's momentum at the end of the step
        q, w = sc.propagate(I_BODY, I_inv, q, w, h0, torque, dt, substeps)
        np.testing.assert_allclose(s.get("q"), q, rtol=0, atol=1e-14)
        np.testing.assert_allclose(s.get("omega"), w, rtol=0, atol=1e-14)

        def rhs(t, y):
            return np.concatenate(sc.rigid_body_rhs(I_BODY, I_inv, y[:4], y[4:], h0 + torque * (t - t0), torque))
        for j in range(round(dt / fine)):
            y = sc.rk4_step(rhs, t0 + j * fine, y, fine)
        np.testing.assert_allclose(s.get("q"), y[:4] / np.linalg.norm(y[:4]), rtol=0, atol=1e-10)
        np.testing.assert_allclose(s.get("omega"), y[4:], rtol=0, atol=1e-10)
        torque_cmd, V, angle = lyapunov_outputs(s.get("q"), s.get("omega"))
        np.testing.assert_allclose(s.get("torque_cmd"), torque_cmd, rtol=0, atol=1e-14)
        assert s.get("V") == pytest.approx(V, rel=1e-14) and s.get("att_error") == pytest.approx(angle, rel=1e-14)
    assert np.linalg.norm(s.get("q") - sc.normalize_quaternion(Q0)) > 1e-2       # the body really turned


# ------------------------------------------------------------------ refused parameters

REFUSED = [
    (SteeringLaw, {"law": 99}, "law = 99"),
    (SteeringLaw, {"law": -1}, "law = -1"),
    (SteeringLaw, {"h_wheel[2]": 0.0}, "h_wheel[2] = 0.0 must be positive"),
    (SteeringLaw, {"rate_norm_max": 0.0}, "rate_norm_max = 0.0 must be positive"),
    (SteeringLaw, {"alpha0": -0.1}, "alpha0 = -0.1 must be >= 0"),
    (SteeringLaw, {"odsr_weights[3]": 0.0}, "odsr_weights[3] = 0.0 must be positive"),
    (SteeringLaw, {"law": 9, "pred_horizon": 1000.0}, "law = 9: pred_horizon / pred_step = 1000.0 / 0.02 must give"),
    (SteeringLaw, {"law": 9, "pred_commit_step": 5.0}, "pred_commit_step = 5.0 s with pred_commit_max = 1.2 s"),
    (CmgArray, {"h_wheel[3]": 0.0}, "h_wheel[3] = 0.0 must be positive"),
    (CmgArray, {"h_wheel[1]": -1.0}, "h_wheel[1] = -1.0 must be positive"),
    (CmgArray, {"gimbal_rate_max": 0.0}, "gimbal_rate_max = 0.0 must be positive"),
    (CmgArray, {"gimbal_bandwidth": -1.0}, "gimbal_bandwidth = -1.0 must be >= 0"),
    (Spacecraft, {"k": 0.0}, "k = 0.0 must be positive"),
    (Spacecraft, {"K[2]": -1.0}, "K[2] = -1.0 must be positive"),
    (Spacecraft, {"I[1,2]": 1.0}, "inertia I = "),
    (Spacecraft, {"q0[1]": 0.0}, "q0 = [0.0, 0.0, 0.0, 0.0]"),
    (Spacecraft, {"omega0[1]": 1e200}, "omega0 = [1e+200, 0.0, 0.0] is too large"),
]


@pytest.mark.parametrize("cls, values, message", REFUSED, ids=[f"{c.__name__}-{next(iter(v))}" for c, v, _ in REFUSED])
def test_a_refused_parameter_is_named_by_configured_slave(cls, values, message):
    with pytest.raises(ValueError) as info:
        configured_slave(cls, {f"x.{k}": v for k, v in values.items()}, "x", "test")
    assert str(info.value).startswith("x.") and message in str(info.value)


@pytest.mark.parametrize("cls, values, message", REFUSED, ids=[f"{c.__name__}-{next(iter(v))}" for c, v, _ in REFUSED])
def test_a_refused_parameter_set_through_fmi_fails_the_step_with_its_name_logged(cls, values, message):
    """Through the setters: no exception leaves the slave (pythonfmu 0.7), do_step returns False
    (fmi2Discard), the error-level log names the parameter and value, the outputs are NaN."""
    slave = cls(instance_name="refusing")
    s = Driven(slave)
    for name, value in values.items():         # element names (h_wheel[2]): one setter call each
        (slave.set_integer if s.kind[name] is Integer else slave.set_real)([s.vr[name]], [value])
    s.initialize()
    assert slave.do_step(0.0, 0.01) is False
    assert any(message in m for m in s.errors()), s.errors()
    outputs = [v.name for v in cls.INTERFACE if v.causality == "output" and v.kind == "Real"]
    assert all(np.all(np.isnan(s.get(name))) for name in outputs)
    assert slave.do_step(0.01, 0.01) is False          # and stays refused


def test_valid_parameters_are_not_refused():
    """The refusals above are the parameters', not the slaves' defaults: each slave steps with them."""
    for cls in (CmgArray, SteeringLaw, Spacecraft):
        s = Driven(cls(instance_name="default"))
        s.initialize()
        s.step(0.0, 0.01)
        assert s.errors() == []


# ------------------------------------------------------------------ Spacecraft: disturbance and commanded target

def test_spacecraft_under_an_external_torque_spins_up_and_reports_the_impulse():
    """At rest, no array, a body torque about principal axis y: omega = tau t / I_y, and impulse_ext =
    R(q) (I omega) = tau t (the axis does not move), the closed form to rounding."""
    tau = np.array([0.0, 0.2, 0.0])
    s = Driven(configured_slave(Spacecraft, params("spacecraft", I=np.diag([15.0, 12.0, 10.0]), **GAINS),
                                "spacecraft", "test"))
    s.set(torque_ext=tau)
    s.initialize()
    assert np.array_equal(s.get("impulse_ext"), np.zeros(3))
    dt = 0.02
    for k in range(250):
        s.step(k * dt, dt)
    np.testing.assert_allclose(s.get("omega"), tau * 5.0 / 12.0, rtol=1e-13, atol=0)
    np.testing.assert_allclose(s.get("impulse_ext"), tau * 5.0, rtol=1e-13, atol=1e-15)
    assert sc.principal_angle(s.get("q")) == pytest.approx(0.2 * 5.0 ** 2 / (2 * 12.0), rel=1e-12)
    H_I = sc.inertial_momentum(s.get("q"), np.diag([15.0, 12.0, 10.0]) @ s.get("omega"))
    np.testing.assert_allclose(H_I, s.get("impulse_ext"), rtol=0, atol=1e-13)


def test_a_commanded_target_equal_to_the_parameter_gives_the_same_run_bit_for_bit():
    """q_target_cmd = Q_TARGET with the parameter left at its start value, against the parameter
    q_target = Q_TARGET with q_target_cmd left at zero: the same outputs, to the last bit."""
    h_cmg, torque = np.array([0.3, -0.1, 0.2]), np.array([0.05, 0.02, -0.04])
    by_param = spacecraft()
    by_input = Driven(configured_slave(Spacecraft, params("spacecraft", I=I_BODY, q0=Q0, omega0=OMEGA0, **GAINS),
                                       "spacecraft", "test"))
    by_input.set(q_target_cmd=Q_TARGET)
    for s in (by_param, by_input):
        s.set(h_cmg=h_cmg, torque_cmg=torque)
        s.initialize()
    for k in range(3):
        for s in (by_param, by_input):
            s.step(k * 0.1, 0.1)
            s.set(h_cmg=h_cmg + torque * 0.1 * (k + 1))
        for name in ("q", "omega", "torque_cmd", "V", "att_error"):
            assert np.array_equal(by_param.get(name), by_input.get(name)), name
    assert by_param.get("att_error") > 0.1              # a real error to be equal in


def test_the_tracking_law_damps_the_rate_error():
    """A commanded target with a rate: torque_cmd = k bv_e + K (omega - R(q_e)^T omega_target) and V with
    the rate error (eqs. 6.4-6.5 on the tracking errors)."""
    q_t, w_t = np.array([0.8, 0.1, -0.5, 0.3]), np.array([0.05, -0.1, 0.2])
    s = Driven(configured_slave(Spacecraft, params("spacecraft", I=I_BODY, q0=Q0, omega0=OMEGA0, **GAINS),
                                "spacecraft", "test"))
    s.set(q_target_cmd=q_t, omega_target=w_t)
    s.initialize()
    qe = sc.error_quaternion(s.get("q"), sc.normalize_quaternion(q_t))
    we = OMEGA0 - sc.rotation_matrix(qe).T @ w_t
    np.testing.assert_allclose(s.get("torque_cmd"), GAINS["k"] * qe[1:] + np.array(GAINS["K"]) * we, rtol=0,
                               atol=1e-15)
    assert s.get("V") == pytest.approx(sc.lyapunov(qe, we, I_BODY, GAINS["k"]), rel=1e-14)
    s.set(omega_target=np.zeros(3))          # the same target held still: the thesis's law on omega
    np.testing.assert_allclose(s.get("torque_cmd"), GAINS["k"] * qe[1:] + np.array(GAINS["K"]) * OMEGA0, rtol=0,
                               atol=1e-15)


@pytest.mark.parametrize("inputs, param, message", [
    ({"q_target_cmd": [1.0, 0.0, 0.0, 0.1]}, True, "give the target by one of them"),
    ({"omega_target": [0.0, 0.1, 0.0]}, False, "omega_target = [0.0, 0.1, 0.0] needs a moving target"),
])
def test_an_ambiguous_target_is_refused_naming_the_variables(inputs, param, message):
    s = Driven(configured_slave(Spacecraft, params("spacecraft", **({"q_target": Q_TARGET} if param else {})),
                                "spacecraft", "test"))
    s.set(**inputs)
    s.initialize()
    assert s.slave.do_step(0.0, 0.01) is False
    assert any(message in m for m in s.errors()), s.errors()


# ------------------------------------------------------------------ the FMI state machine in the slave base
#: the slave base's entry points, by the FMI function that reaches each (pythonfmu's binary calls them)
ENTRY_POINTS = {
    "fmi2SetupExperiment": lambda s: s.setup_experiment(0.0),
    "fmi2EnterInitializationMode": lambda s: s.enter_initialization_mode(),
    "fmi2ExitInitializationMode": lambda s: s.exit_initialization_mode(),
    "fmi2Terminate": lambda s: s.terminate(),
    "fmi2DoStep": lambda s: s.do_step(0.0, 0.01),
    "fmi2GetReal": lambda s: s.get_real([0]),
    "fmi2SetReal": lambda s: s.set_real([0], [0.0]),
}


def _in_state(cls, state):
    s = cls(instance_name=f"gate-{state}")
    steps = {"instantiated": 0, "initialization mode": 2, "step complete": 3, "terminated": 4}[state]
    for call in ("fmi2SetupExperiment", "fmi2EnterInitializationMode", "fmi2ExitInitializationMode",
                 "fmi2Terminate")[:steps]:
        ENTRY_POINTS[call](s)
    s._get_log_queue().clear()
    return s


@pytest.mark.parametrize("cls", [CmgArray, SteeringLaw, Spacecraft])
def test_the_slave_base_refuses_what_the_state_machine_forbids(cls):
    """Under pythonfmu's own binary (win64) the slave base is the only gate: each entry point checks the
    table of fmus/lifecycle.py, logs the refusal at error level in its category and changes nothing
    (do_step returns False, pythonfmu's fmi2Discard)."""
    from fmus import lifecycle
    for state in ("instantiated", "initialization mode", "step complete", "terminated"):
        for call, enter in ENTRY_POINTS.items():
            s = _in_state(cls, state)
            result = enter(s)
            log = [(m.status, m.category, m.msg) for m in s._get_log_queue()]
            if state in lifecycle.ALLOWED[call]:
                assert not [m for m in log if m[1] == lifecycle.REFUSED], (state, call, log)
            else:
                assert log == [(Fmi2Status.error, lifecycle.REFUSED, lifecycle.refusal(call, state))], (state, call)
                assert s._phase == state and (call != "fmi2DoStep" or result is False)
