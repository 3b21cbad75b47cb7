"""Each FMU as a black box through fmpy: validation, standalone behaviour, state, bad input; the CmgArray
and SteeringLaw of another array (support.ARRAY_MODELS) get the checks that depend on the array."""
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu

from cmgphysics import LAWS, pyramid, steer
from cmgphysics.kinematics import GEOMETRIES
from cmgphysics.measures import manipulability

from support import ALL_MODELS, ARRAY_MODELS, ARRAYS, MODELS, ROOT, Slave


def inputs(**columns):
    """A constant input signal table for simulate_fmu from {name: value}."""
    names = list(columns)
    dtype = [("time", float)] + [(n, float) for n in names]
    row = tuple(columns[n] for n in names)
    return np.array([(0.0,) + row, (1e6,) + row], dtype=dtype)


def vec(name, values):
    return {f"{name}[{i + 1}]": float(v) for i, v in enumerate(values)}


@pytest.mark.parametrize("model", ALL_MODELS)
def test_fmpy_validate_reports_no_problems(all_fmu_paths, model):
    assert validate_fmu(str(all_fmu_paths[model])) == []


@pytest.mark.parametrize("model", ALL_MODELS)
def test_every_variable_has_description_and_declared_unit(all_fmu_paths, model):
    md = read_model_description(str(all_fmu_paths[model]))
    units = {u.name for u in md.unitDefinitions}
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    assert md.defaultExperiment is not None and md.defaultExperiment.stopTime is not None
    for v in md.modelVariables:
        assert v.description, v.name
        if v.type == "Real":
            assert v.unit in units, v.name
    outputs = {v.name for v in md.modelVariables if v.causality == "output"}
    assert {u.variable.name for u in md.initialUnknowns} == outputs


def test_steering_declares_direct_feedthrough(fmu_paths):
    md = read_model_description(str(fmu_paths["SteeringLaw"]))
    deps = {u.variable.name: {d.name for d in u.dependencies} for u in md.outputs}
    angles_and_failures = {f"gimbal_angle[{i}]" for i in range(1, 5)} | {f"failed[{i}]" for i in range(1, 5)}
    assert deps["gimbal_rate_cmd[1]"] == {"torque_cmd[1]", "torque_cmd[2]", "torque_cmd[3]"} | angles_and_failures
    assert deps["m"] == angles_and_failures


def test_documentation_is_bundled(all_fmu_paths, tmp_path):
    import zipfile
    for model in ALL_MODELS:
        with zipfile.ZipFile(all_fmu_paths[model]) as z:
            doc = z.read("documentation/index.html").decode()
        assert "Sign convention" in doc and "<table>" in doc
        # the array's FMUs say which array they are built for, with its table of units
        assert ("<h2>The array</h2>" in doc) == (model != "Spacecraft")
        # written for a tool user who has only the .fmu: no module of cmgsim's, no link to the page itself,
        # what a host gets for each call sequence, the laws by code where there are laws
        assert not [w for w in ("cmgphysics", "orchestrator", "fmus.", "slave_for", "LAWS", "index.html") if w in doc]
        assert "<h2>What a host gets</h2>" in doc and "fmi2DoStep is" not in doc and "fmi2Discard" in doc
        assert ("<h2>Steering laws</h2>" in doc) == model.startswith("SteeringLaw")
        if model.startswith("SteeringLaw"):     # the predictive law where it steers the array, else DSEA
            default = "<td>9 (default)</td><td>predictive</td>" if model in ("SteeringLaw", "SteeringLaw_roof4") \
                else "<td>8 (default)</td><td>dsea</td>"
            assert default in doc and doc.count("(default)</td>") == 1 and "--start-values law 8" in doc
        assert ("Tunable (a host may change them between steps" in doc) == (not model.startswith("CmgArray"))


@pytest.mark.parametrize("model", ["CmgArray", "SteeringLaw", *ARRAY_MODELS])
def test_the_model_description_records_the_array_it_was_built_for(all_fmu_paths, model):
    """Its VendorAnnotations (read back by orchestrator.fmi.recorded_geometry) hold the geometry of the
    registry: key, number of gimbals, the unit table at the default skew angle; its vectors have n elements."""
    from orchestrator.fmi import recorded_geometry
    record = recorded_geometry(all_fmu_paths[model])
    geometry = GEOMETRIES[model.partition("_")[2] or "pyramid4"]
    assert (record["key"], record["n"], record["parametric"]) == (geometry.key, geometry.n, True)
    assert record["skew_deg"] == geometry.skew_deg
    np.testing.assert_array_equal([u[0] for u in record["units"]], [u.gimbal_axis for u in geometry.units()])
    np.testing.assert_array_equal([u[1] for u in record["units"]], [u.spin_axis for u in geometry.units()])
    md = read_model_description(str(all_fmu_paths[model]))
    assert sum(v.name.startswith("failed[") for v in md.modelVariables) == geometry.n
    assert geometry.name in md.description or model == "SteeringLaw"
    assert recorded_geometry(all_fmu_paths["Spacecraft"]) is None


def test_a_fixed_table_has_no_skew_angle_parameter(tmp_path):
    """The box is a fixed table (the pyramid at 90 deg, which skew_angle's range excludes): its FMUs have no
    skew_angle, say so, and run."""
    from orchestrator.build import array_specs, build_fmus
    paths = build_fmus(tmp_path, [s.model for s in array_specs("box")])
    for model, path in paths.items():
        md = read_model_description(str(path))
        assert not any(v.name == "skew_angle" for v in md.modelVariables), model
        assert "no skew angle" in md.description
        assert validate_fmu(str(path)) == []
    sigma = np.array([0.4, -0.9, 1.3, 0.2])
    res = simulate_fmu(str(paths["SteeringLaw_box"]), stop_time=0.1, step_size=0.1, start_values={"law": 0},
                       input=inputs(**vec("torque_cmd", [0.3, -0.2, 0.25]), **vec("gimbal_angle", sigma)),
                       output=["m"])
    J = GEOMETRIES["box"].array().jacobian(sigma)
    assert res["m"][0] == pytest.approx(manipulability(J), rel=1e-12) and manipulability(J) != pytest.approx(
        manipulability(pyramid(1.0).jacobian(sigma)))


# ------------------------------------------------------------------ standalone behaviour

@pytest.mark.parametrize("key", ["pyramid4", ARRAYS[0]])
def test_cmg_array_integrates_a_constant_rate_exactly(all_fmu_paths, key):
    model = "CmgArray" if key == "pyramid4" else f"CmgArray_{key}"
    n = GEOMETRIES[key].n
    rate = np.resize([0.3, -0.2, 0.1, 0.25, -0.15], n)
    sigma0 = np.resize([0.1, 0.0, -0.3, 0.2, 0.35], n)
    res = simulate_fmu(str(all_fmu_paths[model]), stop_time=2.0, step_size=0.01,
                       start_values=vec("gimbal_angle0", sigma0), input=inputs(**vec("gimbal_rate_cmd", rate)),
                       output=[f"gimbal_angle[{i}]" for i in range(1, n + 1)] + [f"h[{i}]" for i in range(1, 4)]
                       + [f"torque[{i}]" for i in range(1, 4)])
    sigma = np.column_stack([res[f"gimbal_angle[{i}]"] for i in range(1, n + 1)])
    expected = sigma0 + np.outer(res["time"], rate)
    assert np.max(np.abs(sigma - expected)) < 1e-12
    arr = GEOMETRIES[key].array(1.0)
    h = np.column_stack([res[f"h[{i}]"] for i in range(1, 4)])
    tq = np.column_stack([res[f"torque[{i}]"] for i in range(1, 4)])
    assert np.allclose(h, [arr.momentum(s) for s in sigma], atol=1e-12)
    assert np.allclose(tq, [arr.jacobian(s) @ rate for s in sigma], atol=1e-12)
    # torque is dh/dt: compare with the finite difference of the recorded momentum
    dh = np.diff(h, axis=0) / 0.01
    assert np.max(np.abs(dh - 0.5 * (tq[1:] + tq[:-1]))) < 1e-4


def test_cmg_array_rate_limit_and_first_order_loop(fmu_paths):
    res = simulate_fmu(str(fmu_paths["CmgArray"]), stop_time=1.0, step_size=0.01,
                       start_values={"gimbal_rate_max": 0.5, "gimbal_bandwidth": 20.0},
                       input=inputs(**vec("gimbal_rate_cmd", [2.0, -0.2, 0.0, 0.0])),
                       output=["gimbal_rate[1]", "gimbal_rate[2]", "gimbal_angle[1]"])
    t = res["time"]
    # gimbal 1 is commanded 2 rad/s, saturates at 0.5; both follow 1 - exp(-20 t)
    assert np.allclose(res["gimbal_rate[1]"], 0.5 * (1 - np.exp(-20 * t)), atol=1e-12)
    assert np.allclose(res["gimbal_rate[2]"], -0.2 * (1 - np.exp(-20 * t)), atol=1e-12)
    assert np.allclose(res["gimbal_angle[1]"], 0.5 * (t - (1 - np.exp(-20 * t)) / 20), atol=1e-12)


@pytest.mark.parametrize("code", sorted(LAWS))
@pytest.mark.parametrize("key", ["pyramid4", ARRAYS[0]])
def test_steering_delivers_the_requested_torque_away_from_singularities(all_fmu_paths, key, code):
    from cmgphysics.steering import law_refusal
    model, array = ("SteeringLaw" if key == "pyramid4" else f"SteeringLaw_{key}"), GEOMETRIES[key].array(1.0)
    # away from singularities (the extended Jacobian's own, law 3, too), but not so far that SR's
    # regularization vanishes below rounding
    sigma = np.array({"pyramid4": [0.4, -0.9, 1.3, 0.2], "roof6": [0.8, -0.8, -2.0, 1.9, -0.8, -0.7]}[key])
    assert 0.5 < manipulability(array.jacobian(sigma)) < 2.0
    tau = np.array([0.3, -0.2, 0.25])
    if law_refusal(code, array):      # the thesis's law on six gimbals: refused, naming the law and the array
        _fails_with_message(all_fmu_paths[model], {"law": code}, None, [f"law = {code}", array.name])
        return
    # the inputs as start values: held exactly (an input table's interpolation can move them by an ulp)
    res = simulate_fmu(str(all_fmu_paths[model]), stop_time=0.5, step_size=0.1,
                       start_values={"law": code, **vec("torque_cmd", tau), **vec("gimbal_angle", sigma)},
                       output=[f"torque_out[{i}]" for i in range(1, 4)] + ["m"])
    out = np.column_stack([res[f"torque_out[{i}]"] for i in range(1, 4)])
    err = np.linalg.norm(out - tau, axis=1).max()
    # the FMU delivers what its law computes (the physics core, in this process)
    J = array.jacobian(sigma)
    core = np.array([J @ steer(code, array, sigma, tau, t).rate for t in res["time"]])
    np.testing.assert_allclose(out, core, rtol=0, atol=1e-12)
    if LAWS[code].exact:
        assert err < 1e-9
    elif LAWS[code].name in ("sr_inverse", "gsr_inverse"):
        # SR/GSR: within the regularization's bound (steering.sr_inverse / gsr_inverse docstrings)
        lam_min = np.linalg.eigvalsh(J @ J.T)[0]
        alpha = 0.01 * np.exp(-10.0 * np.linalg.det(J @ J.T))
        eps = 0.01 if code == 2 else 0.0
        bound = alpha * (1 + 2 * eps) / (lam_min + alpha * (1 - 2 * eps)) * np.linalg.norm(tau)
        assert 0 < err <= bound


def test_spacecraft_coasting_conserves_momentum_and_energy(fmu_paths):
    I = np.array([[15.0, 0.4, -0.3], [0.4, 12.0, 0.2], [-0.3, 0.2, 10.0]])
    w0 = np.array([0.1, -0.05, 0.2])
    sv = {f"I[{i + 1},{j + 1}]": I[i, j] for i in range(3) for j in range(3)}
    sv.update(vec("omega0", w0))
    res = simulate_fmu(str(fmu_paths["Spacecraft"]), stop_time=60.0, step_size=0.1, start_values=sv,
                       output=[f"q[{i}]" for i in range(1, 5)] + [f"omega[{i}]" for i in range(1, 4)])
    w = np.column_stack([res[f"omega[{i}]"] for i in range(1, 4)])
    Iw = w @ I.T
    H = np.linalg.norm(Iw, axis=1)
    E = 0.5 * np.einsum("ki,ki->k", w, Iw)
    assert np.max(np.abs(H - H[0])) / H[0] < 1e-9
    assert np.max(np.abs(E - E[0])) / E[0] < 1e-9
    assert np.ptp(w[:, 0]) > 1e-3  # the body really tumbles (not a trivial constant)


# ------------------------------------------------------------------ state save and restore

def test_dsea_memory_is_fmu_state(fmu_paths):
    """Two steps where DSEA's remembered signs decide the rates (Algorithm 2 keeps them; a fresh start
    would choose the opposite ones): the FMU agrees with the physics core carrying the memory, and a
    fresh instance given the serialized state does too."""
    sigma, tau1, tau2 = [-1.781, 2.7, 1.932, 0.477], [-1.377, -0.355, -0.531], [-1.666, -1.286, -0.873]
    arr = pyramid(1.0)
    kept = steer(8, arr, sigma, tau2, 0.01, memory=steer(8, arr, sigma, tau1, 0.0).memory)
    fresh = steer(8, arr, sigma, tau2, 0.01)
    assert np.abs(kept.rate - fresh.rate).max() > 1.0
    names = [f"gimbal_rate_cmd[{i}]" for i in range(1, 5)]
    s = Slave(fmu_paths["SteeringLaw"], {"law": 8})
    s.fmu.enterInitializationMode()
    s.set({**vec("gimbal_angle", sigma), **vec("torque_cmd", tau1)})
    s.fmu.exitInitializationMode()
    s.fmu.doStep(0.0, 0.01)                    # the step made with tau1 leaves its signs in the memory
    s.set(vec("torque_cmd", tau2))
    np.testing.assert_allclose(s.get(names), kept.rate, rtol=0, atol=1e-12)
    blob = s.fmu.serializeFMUstate(s.fmu.getFMUstate())
    other = Slave(fmu_paths["SteeringLaw"], {"law": 8})
    other.fmu.enterInitializationMode(); other.fmu.exitInitializationMode()
    other.fmu.setFMUstate(other.fmu.deSerializeFMUstate(blob))
    np.testing.assert_allclose(other.get(names), kept.rate, rtol=0, atol=1e-12)
    s.close()
    other.close()


@pytest.mark.parametrize("model,start,inp", [
    ("CmgArray", {"gimbal_bandwidth": 5.0}, vec("gimbal_rate_cmd", [0.3, -0.1, 0.2, 0.05])),
    ("SteeringLaw", {"law": 2}, {**vec("torque_cmd", [0.2, 0.1, -0.1]), **vec("gimbal_angle", [0.3, 0.1, -0.2, 0.4])}),
    # DSEA with every gimbal anti-saturated (Valk et al.'s external singularity): its sign memory is state
    ("SteeringLaw", {"law": 8}, {**vec("torque_cmd", [-1.0, 0.05, 0.0]),
                                 **vec("gimbal_angle", np.deg2rad([-90.0, 180.0, 90.0, 0.0]))}),
    ("Spacecraft", {**vec("q0", [0.7071, 0.7071, 0, 0]), **vec("omega0", [0.01, -0.02, 0.03])},
     {**vec("h_cmg", [0.1, 0.2, -0.1]), **vec("torque_cmg", [0.05, -0.02, 0.01])}),
    (ARRAY_MODELS[0], {"gimbal_bandwidth": 5.0}, vec("gimbal_rate_cmd", [0.3, -0.1, 0.2, 0.05, -0.25, 0.15])),
    (ARRAY_MODELS[1], {"law": 2}, {**vec("torque_cmd", [0.2, 0.1, -0.1]),
                                   **vec("gimbal_angle", [0.3, 0.1, -0.2, 0.4, -0.6, 0.8])}),
])
def test_state_save_restore_and_serialize_are_bit_identical(all_fmu_paths, model, start, inp):
    fmu_paths = all_fmu_paths
    s = Slave(fmu_paths[model], start)
    s.fmu.enterInitializationMode()
    s.set(inp)
    s.fmu.exitInitializationMode()
    t, h = 0.0, 0.05
    for _ in range(7):
        s.fmu.doStep(t, h); t += h
    state = s.fmu.getFMUstate()
    blob = s.fmu.serializeFMUstate(state)
    t_saved = t

    def nine_steps(slave):
        rows, t = [], t_saved
        for _ in range(9):
            slave.fmu.doStep(t, h)
            t += h
            rows.append(slave.outputs())
        return np.array(rows)

    first = nine_steps(s)
    s.fmu.setFMUstate(state)                    # restore in place (det_Je: NaN for six gimbals, in both)
    assert np.array_equal(first, nine_steps(s), equal_nan=True)
    other = Slave(fmu_paths[model])             # and into a fresh instance from the serialized bytes
    other.fmu.enterInitializationMode(); other.fmu.exitInitializationMode()
    other.fmu.setFMUstate(other.fmu.deSerializeFMUstate(blob))
    assert np.array_equal(first, nine_steps(other), equal_nan=True)
    # the state really moved (the comparison is not between constants); SteeringLaw's GSR dither moves with t
    if start.get("law") != 8:            # DSEA's outputs are constant for constant inputs once its signs are set
        assert not np.array_equal(first[0], first[-1])
    s.fmu.freeFMUstate(state)
    s.close()
    other.close()


# ------------------------------------------------------------------ bad input

def _fails_with_message(path, start, inp, expect):
    """A value the FMU refuses, with a message at error level naming the variable.  A parameter
    ``configure`` refuses fails fmi2ExitInitializationMode with fmi2Error: the instance is then in the
    error state, where fmi2Terminate is an illegal call and fmi2Reset and fmi2FreeInstance work
    (fmus/lifecycle.py).  A non-finite value is refused at its fmi2SetReal (fmi2Error), before
    initialization (start) or after it (inp), and the instance is as it was: it initializes and steps."""
    s = Slave(path)
    nonfinite = {k: v for k, v in start.items() if not np.isfinite(v)}
    if nonfinite:
        with pytest.raises(FMICallException) as info:
            s.set(nonfinite)
        assert info.value.status == 3
    s.set({k: v for k, v in start.items() if k not in nonfinite})
    s.fmu.enterInitializationMode()
    if inp is None and not nonfinite:
        with pytest.raises(FMICallException) as info:
            s.fmu.exitInitializationMode()
        assert info.value.status == 3
        assert any(status == 3 and all(e in m for e in expect) for status, m in s.log), s.log
        with pytest.raises(FMICallException) as info:
            s.fmu.terminate()
        assert info.value.status == 3 and "fmi2Terminate is not allowed in state error" in s.log[-1][1]
        s.fmu.reset()
        s.close(terminate=False)
        return
    s.fmu.exitInitializationMode()
    if inp is not None:
        with pytest.raises(FMICallException) as info:
            s.set(inp)
        assert info.value.status == 3
    assert any(status == 3 and all(e in m for e in expect) for status, m in s.log), s.log
    s.fmu.doStep(0.0, 0.1)
    assert np.all(np.isfinite(s.outputs()))
    s.close()


@pytest.mark.parametrize("model,start,inp,expect", [
    ("CmgArray", {}, vec("gimbal_rate_cmd", [0, np.nan, 0, 0]), ["gimbal_rate_cmd[2] = nan is not finite"]),
    ("CmgArray", {"h_wheel[3]": 0.0}, None, ["h_wheel[3] = 0.0", "positive"]),
    ("SteeringLaw", {}, vec("torque_cmd", [np.inf, 0, 0]), ["torque_cmd[1] = inf"]),
    ("SteeringLaw", {"law": len(LAWS)}, None, [f"law = {len(LAWS)}", "unknown steering law"]),
    ("SteeringLaw", {"h_wheel[1]": -1.0}, None, ["h_wheel[1] = -1.0"]),
    ("SteeringLaw", {"mu": -1000.0}, None, ["mu = -1000.0 must be >= 0"]),
    ("Spacecraft", {"q0[1]": 0.0}, None, ["q0", "cannot be normalized"]),
    ("Spacecraft", {"q_target[1]": np.nan}, None, ["q_target[1] = nan is not finite"]),
    ("Spacecraft", {"I[1,2]": 2.0}, None, ["inertia I", "not symmetric"]),
    ("Spacecraft", {"I[3,3]": -1.0}, None, ["inertia I", "not positive definite"]),
    ("Spacecraft", {}, vec("h_cmg", [0, 0, np.nan]), ["h_cmg[3] = nan"]),
])
def test_bad_input_fails_with_a_message_naming_the_variable(fmu_paths, model, start, inp, expect):
    _fails_with_message(fmu_paths[model], start, inp, expect)


def _bound_probes():
    """(model, variable, value, refused) around each declared min and max: beyond it refused; at it refused
    where the description says the bound is excluded (FMI 2.0's min and max are inclusive), taken otherwise."""
    from orchestrator.build import FMUS
    probes = []
    for spec in FMUS:
        for var in spec.slave_class().INTERFACE:
            name = next(var.elements())[0]
            for bound, beyond in ((var.low, -1), (var.high, 1)):
                if bound is not None:
                    typed = int if var.kind == "Integer" else float
                    probes += [(spec.model, name, typed(bound + beyond), True),
                               (spec.model, name, typed(bound), var.strict)]
    return probes


@pytest.mark.parametrize("model,name,value,refused", _bound_probes())
def test_the_declared_min_and_max_are_what_the_fmu_takes(fmu_paths, model, name, value, refused):
    """What a tool's parameter dialog allows from the model description (min, max, and the bounds a
    description excludes: test_fmi_rules) is what the FMU takes, the first element of a vector for all."""
    if refused:
        _fails_with_message(fmu_paths[model], {name: value}, None, [f"{name} = {value!r}"])
    else:
        s = Slave(fmu_paths[model], {name: value})
        s.fmu.enterInitializationMode()
        s.fmu.exitInitializationMode()
        s.fmu.doStep(0.0, 0.1)
        s.close()


def test_a_rejected_input_neither_crashes_nor_corrupts_the_process(fmu_paths, tmp_path):
    """Regression: an exception escaping a pythonfmu 0.7 slave corrupted the heap (abort at exit)."""
    import subprocess
    import sys
    code = f"""
from fmpy import simulate_fmu
from fmpy.fmi1 import FMICallException
for _ in range(3):
    for sv in ({{"law": 99}}, {{"h_wheel[2]": -1.0}}):
        try:
            simulate_fmu({str(fmu_paths["SteeringLaw"])!r}, stop_time=0.2, step_size=0.1, start_values=sv)
        except FMICallException as exc:
            assert exc.status == 3, exc
        else:
            raise AssertionError("the refusal was not reported")
res = simulate_fmu({str(fmu_paths["SteeringLaw"])!r}, stop_time=0.2, step_size=0.1, output=["m"])
print("m", res["m"][-1])
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "corrupted" not in r.stderr and "m 1.08" in r.stdout


# ------------------------------------------------------------------ what a plain host sees

#: fmpy as a user runs it: no debug logging, its default logger (which prints "[ERROR] message"), in a
#: fresh process; prints what came back
PLAIN_HOST = """
import json, sys
from fmpy import simulate_fmu
from fmpy.fmi1 import FMICallException
try:
    simulate_fmu(sys.argv[1], start_values=json.loads(sys.argv[2]))
    print("returned")
except FMICallException as exc:
    print("raised", exc)
"""


@pytest.mark.parametrize("model,start,expect", [
    ("SteeringLaw", {"law": 99}, "SteeringLaw (SteeringLaw), evaluating outputs at t = 0: law = 99: unknown steering "
                                "law 99; choose one of: 0 pseudoinverse, "),
    ("CmgArray", {"h_wheel[3]": 0.0}, "CmgArray (CmgArray), evaluating outputs at t = 0: h_wheel[3] = 0.0 must be "
                                      "positive"),
    ("Spacecraft", {"I[3,3]": -1.0}, "Spacecraft (Spacecraft), evaluating outputs at t = 0: inertia I = [[15.0, 0.0, "
                                     "0.0], [0.0, 12.0, 0.0], [0.0, 0.0, -1.0]] is not positive definite"),
])
def test_a_plain_host_learns_that_and_why_a_parameter_was_refused(fmu_paths, model, start, expect):
    """fmpy.simulate_fmu with its defaults: fmi2ExitInitializationMode fails with fmi2Error and the
    reason, naming the parameter, reaches fmpy's default logger without debug logging
    (fmus/native/fmi2_front.c; pythonfmu alone returned fmi2OK, logged nothing and gave NaN rows)."""
    import json
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-c", PLAIN_HOST, str(fmu_paths[model]), json.dumps(start)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[-1] == "raised fmi2ExitInitializationMode failed with status 3 (error).", r.stdout
    assert [line for line in lines if line.startswith("[")] == [line for line in lines if line.startswith(
        "[ERROR] " + expect)] and len(lines) == 2, r.stdout


def test_after_a_refusal_a_plain_host_can_reset_and_free_the_instance(fmu_paths):
    """fmi2Error leaves the instance sound (unlike the fmi2Fatal of an exception in pythonfmu 0.7): in
    the error state fmi2Terminate is refused as the FMI state machine says, fmi2Reset and
    fmi2FreeInstance work, and after the reset the same instance runs."""
    import subprocess
    import sys
    code = f"""
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
path = {str(fmu_paths["SteeringLaw"])!r}
md = read_model_description(path)
vr = {{v.name: v.valueReference for v in md.modelVariables}}
fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=md.coSimulation.modelIdentifier)
fmu.instantiate()                     # fmpy's default callbacks, loggingOn false
fmu.setupExperiment(startTime=0.0)
fmu.setInteger([vr["law"]], [99])
fmu.enterInitializationMode()
try:
    fmu.exitInitializationMode()
except FMICallException as exc:
    print("exitInitializationMode", exc.status)
try:
    fmu.terminate()                   # fmpy raises on any status worse than fmi2Warning
except FMICallException as exc:
    print("terminate", exc.status)
fmu.reset()
fmu.setupExperiment(startTime=0.0)
fmu.setInteger([vr["law"]], [0])
fmu.setReal([vr["torque_cmd[1]"]], [1.0])
fmu.enterInitializationMode()
fmu.exitInitializationMode()
fmu.doStep(0.0, 0.01)
print("m", fmu.getReal([vr["m"]])[0])
fmu.terminate()
fmu.freeInstance()
print("freed")
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "corrupted" not in r.stderr, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].startswith("[ERROR] SteeringLaw (SteeringLaw), evaluating outputs at t = 0: law = 99: unknown")
    assert lines[1] == "exitInitializationMode 3"
    assert lines[2].startswith("[ERROR] fmi2Terminate is not allowed in state error (allowed in: step complete, "
                               "step failed); the call is refused and changes nothing (the instance failed before: "
                               "SteeringLaw (SteeringLaw), evaluating outputs at t = 0: law = 99"), r.stdout
    assert lines[3:] == ["terminate 3", "m 1.0884851649026996", "freed"], r.stdout


def test_a_plain_host_learns_why_a_step_failed(fmu_paths):
    """A failing step (here a disturbance that overflows the momentum) is fmi2Discard with
    fmi2Terminated: fmpy then stops and returns the rows so far, the last at the step's start, the
    last successful time, with the values of that time (FMI 2.0 lets a host read them); its reason
    reaches fmpy's default logger without debug logging."""
    import subprocess
    import sys
    code = f"""
import numpy as np
from fmpy import simulate_fmu
sig = np.array([(0.0, 0.0), (0.5, 0.0), (0.5, 1e308), (1.0, 1e308)],
               dtype=[("time", float), ("torque_ext[1]", float)])
res = simulate_fmu({str(fmu_paths["Spacecraft"])!r}, input=sig, stop_time=1.0, output_interval=0.1,
                   output=["omega[1]", "q[1]"])
print("last", res["time"][-1], res["omega[1]"][-1], res["q[1]"][-1])
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    errors = [line for line in r.stdout.splitlines() if line.startswith("[ERROR]")]
    assert errors and errors[0].startswith("[ERROR] Spacecraft (Spacecraft), do_step at t = 0.5: the attitude "
                                           "quaternion overflowed over the step"), r.stdout
    last = r.stdout.splitlines()[-1].split()
    assert last[:2] == ["last", "0.5"] and float(last[2]) == 0.0 and float(last[3]) == 1.0, r.stdout


def test_a_refusal_a_getter_finds_fails_it_and_then_initialization_is_refused(fmu_paths):
    """An output read in initialization mode evaluates the model first (the orchestrator's set-up does):
    that fmi2GetReal fails, the instance enters the error state, and fmi2ExitInitializationMode is then
    an illegal call, whose message gives the failure (fmus/lifecycle.py)."""
    s = Slave(fmu_paths["SteeringLaw"], {"law": 99})
    s.fmu.enterInitializationMode()
    with pytest.raises(FMICallException) as info:
        s.get(["m"])
    assert info.value.status == 3
    with pytest.raises(FMICallException) as info:
        s.fmu.exitInitializationMode()
    assert info.value.status == 3
    errors = [m for status, m in s.log if status == 3]
    assert len(errors) == 2 and "law = 99" in errors[0], s.log
    assert errors[1] == ("fmi2ExitInitializationMode is not allowed in state error (allowed in: initialization "
                         "mode); the call is refused and changes nothing (the instance failed before: "
                         f"{errors[0]})"), s.log
    assert np.isnan(s.get(["m"])[0])        # a get is allowed in the error state, for diagnosis
    s.close(terminate=False)


@pytest.mark.parametrize("logging_on", [False, True])
def test_errors_reach_the_host_whatever_logging_on_and_the_rest_only_with_it(fmu_paths, logging_on):
    """Probes: pythonfmu's own fmi2Discard message for a status inquiry it does not answer, and a bad
    value reference, which the slave logs at error level and whose call fails with fmi2Error."""
    from orchestrator.fmi import instantiate, release
    name = f"quiet{int(logging_on)}"
    md = read_model_description(str(fmu_paths["CmgArray"]))
    fmu, log = instantiate(fmu_paths["CmgArray"], name, md, logging_on=logging_on)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    with pytest.raises(FMICallException) as info:
        fmu.getRealStatus(0)                    # fmi2DoStepStatus: pythonfmu answers fmi2LastSuccessfulTime only
    assert info.value.status == 2
    assert log == ([(2, "Invalid status inquiry for fmi2GetRealStatus")] if logging_on else [])
    log.clear()
    with pytest.raises(FMICallException) as info:
        fmu.getReal([9999])
    assert info.value.status == 3
    assert log == [(3, "fmi2GetReal: valueReference 9999: no variable of this FMU; the call is refused")]
    fmu.terminate()
    fmu.freeInstance()
    release(name)


def test_after_a_failure_outputs_are_nan_and_every_step_is_refused(fmu_paths):
    s = Slave(fmu_paths["CmgArray"], {"h_wheel[1]": -1.0})
    s.fmu.enterInitializationMode()
    with pytest.raises(FMICallException) as info:
        s.fmu.exitInitializationMode()
    assert info.value.status == 3
    assert any("h_wheel[1] = -1.0 must be positive" in m for _, m in s.log)
    for t in (0.0, 0.1):
        with pytest.raises(FMICallException) as info:
            s.fmu.doStep(t, 0.1)
        assert info.value.status == 3 and s.log[-1][1].startswith("fmi2DoStep is not allowed in state error")
    assert np.all(np.isnan(s.get(["h[1]", "torque[2]"])))
    s.close(terminate=False)


@pytest.mark.parametrize("call,expect", [
    (lambda s: s.fmu.getReal([s.vr["failed[1]"]]), "failed[1] is not of type Real"),
    (lambda s: s.fmu.setReal([s.vr["h[2]"]], [1.0]), "h[2] is an output and cannot be set"),
    (lambda s: s.fmu.getBoolean([s.vr["h_wheel[1]"]]), "h_wheel[1] is not of type Boolean"),
    (lambda s: s.fmu.getReal([9999]), "valueReference 9999: no variable of this FMU"),
])
def test_a_bad_value_reference_is_refused_and_the_instance_steps_on(fmu_paths, call, expect):
    """pythonfmu's own getters raise TypeError/KeyError here, which corrupts the instance (fmus/base.py);
    these refuse the call and change nothing."""
    s = Slave(fmu_paths["CmgArray"])
    s.fmu.enterInitializationMode()
    s.fmu.exitInitializationMode()
    with pytest.raises(FMICallException) as info:
        call(s)
    assert info.value.status == 3           # the call itself fails (fmus/native/fmi2_front.c)
    assert any(status == 3 and expect in m for status, m in s.log), s.log
    s.fmu.doStep(0.0, 0.1)
    assert np.all(np.isfinite(s.outputs()))
    s.close()


def test_set_and_get_keep_element_order_and_types(fmu_paths):
    """The fast get/set tables (fmus/base.py) map every structured element to its own array slot."""
    s = Slave(fmu_paths["Spacecraft"], {f"I[{r},{c}]": 10.0 * r + c if r == c else 0.5
                                        for r in (1, 2, 3) for c in (1, 2, 3)})
    s.fmu.enterInitializationMode()
    s.fmu.exitInitializationMode()
    got = s.get([f"I[{r},{c}]" for r in (1, 2, 3) for c in (1, 2, 3)])
    assert got.tolist() == [11.0, 0.5, 0.5, 0.5, 22.0, 0.5, 0.5, 0.5, 33.0]
    st = Slave(fmu_paths["SteeringLaw"], {"law": 2})
    st.fmu.enterInitializationMode()          # no get before it (FMI 2.0)
    assert st.fmu.getInteger([st.vr["law"]]) == [2]
    st.fmu.setBoolean([st.vr["failed[3]"]], [True])
    assert st.fmu.getBoolean([st.vr[f"failed[{i}]"] for i in range(1, 5)]) == [False, False, True, False]
    s.close()
    st.fmu.exitInitializationMode()
    st.close()


def test_instantiating_again_and_again_leaks_no_slave_class(fmu_paths):
    """pythonfmu 0.7 re-runs the FMU script at every instantiation and keeps what it defines; the
    build makes that script an import (orchestrator/build.py).  300 instances of each FMU, in a
    fresh process: no new class objects, one sys.path entry per FMU, and a clean exit (the script's
    namespace must survive pythonfmu's extra reference release)."""
    import subprocess
    import sys
    code = f"""
import gc, sys
sys.path.insert(0, {str(ROOT)!r})
from orchestrator.fmi import instantiate, release
paths = {[str(p) for p in fmu_paths.values()]!r}
before = len(sys.path)
for k in range(300):
    for i, p in enumerate(paths):
        fmu, _ = instantiate(p, f"leak{{i}}_{{k}}")
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        fmu.doStep(0.0, 0.01)
        fmu.terminate()
        fmu.freeInstance()
        release(f"leak{{i}}_{{k}}")
gc.collect()
names = ("CmgArray", "SteeringLaw", "Spacecraft")
print("classes", sum(1 for o in gc.get_objects() if isinstance(o, type) and o.__name__ in names))
print("path_growth", len(sys.path) - before)
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    out = dict(line.split() for line in r.stdout.splitlines())
    assert int(out["classes"]) == 3          # one per FMU, however many instances
    assert int(out["path_growth"]) <= len(fmu_paths)


def test_cmgsim_validate_runs_every_fmu_quietly(fmu_paths):
    import subprocess
    import sys
    fmu_dir = next(iter(fmu_paths.values())).parent
    r = subprocess.run([sys.executable, "-m", "orchestrator.cli", "validate", "--fmus", str(fmu_dir)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    rows = [line.split() for line in r.stdout.splitlines() if line.split()[:1] and line.split()[0] in fmu_paths]
    assert sorted(row[0] for row in rows) == sorted(fmu_paths) and all(row[2:4] == ["0", "ok"] for row in rows)
    assert "Warning" not in r.stdout + r.stderr      # every input the checks leave out was given


def test_cmgsim_validate_array_runs_the_array_s_fmus(array_fmu_paths):
    import subprocess
    import sys
    fmu_dir = next(iter(array_fmu_paths.values())).parent
    r = subprocess.run([sys.executable, "-m", "orchestrator.cli", "validate", "--fmus", str(fmu_dir), "--array",
                        ARRAYS[0]], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    rows = [line.split() for line in r.stdout.splitlines() if line.split()[:1] and line.split()[0] in ARRAY_MODELS]
    assert sorted(row[0] for row in rows) == sorted(ARRAY_MODELS) and all(row[2:4] == ["0", "ok"] for row in rows)


def test_the_fmu_script_namespace_keeps_an_exact_reference_count(fmu_paths):
    """pythonfmu 0.7 releases a reference to the FMU script's namespace at every instantiation
    that it never took; the script takes one per run (orchestrator/build.py).  After 30 instances,
    with the module dropped, the namespace's count must be exactly the references that exist: a
    shortfall frees it while still in use (glibc's "corrupted double-linked list" at exit)."""
    import subprocess
    import sys
    code = f"""
import gc, sys
sys.path.insert(0, {str(ROOT)!r})
from orchestrator.fmi import instantiate, release
for k in range(30):
    fmu, _ = instantiate({str(fmu_paths["CmgArray"])!r}, f"ns{{k}}")
    fmu.freeInstance()
    release(f"ns{{k}}")
ns = sys.modules.pop("cmg_array_fmu").__dict__
gc.collect()
held = 0         # references to ns that exist: entries of the containers that refer to it
for r in gc.get_referrers(ns):
    items = r.values() if isinstance(r, dict) else r if isinstance(r, (list, tuple)) else ()
    held += sum(1 for x in items if x is ns)
print(sys.getrefcount(ns) - 1, held)             # - 1: getrefcount's own argument
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    refcount, held = map(int, r.stdout.split())
    assert held >= 1 and refcount == held       # here: the global name ns, nothing unaccounted for


HOST_FIRST = """
import sys
sys.path.insert(0, {root!r})
import cmgphysics.linalg, fmus.base         # the host's own copies, imported before any FMU runs
from orchestrator.run import run_scenario
res = run_scenario({scenario!r}, out_dir=sys.argv[2], fmu_dir=sys.argv[1], stop_time=0.1, figures=False,
                   compare_reference=False, rebuild=False)
print("ran", res.summary["steps"])
"""

FMU_FIRST = """
import sys
sys.path.insert(0, {root!r})
from orchestrator.run import run_scenario
run_scenario({scenario!r}, out_dir=sys.argv[2], fmu_dir=sys.argv[1], stop_time=0.1, figures=False,
             compare_reference=False, rebuild=False)
import cmgphysics, fmus.base
print(cmgphysics.__file__, fmus.base.__file__)
"""


def _without(fmu: Path, dest: Path, suffix: str) -> Path:
    """A copy of an FMU without the files whose names end in suffix."""
    import zipfile
    with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            if not item.filename.endswith(suffix):
                zout.writestr(item, zin.read(item.filename))
    return dest


def test_an_fmu_runs_the_code_it_carries_whatever_the_host_imported(fmu_paths, tmp_path):
    """The FMUs import their bundled cmgphysics and base under private names (orchestrator/build.py):
    with linalg.py left out of them, a process that imported its own cmgphysics.linalg first cannot
    lend it to the FMUs (the run fails naming the missing module), and a process that ran the FMUs
    first still imports the source tree's packages."""
    import subprocess
    import sys
    root = ROOT
    scenario = str(root / "scenarios" / "sim1_constant_torque.toml")
    broken = tmp_path / "broken"
    broken.mkdir()
    for model, path in fmu_paths.items():
        _without(path, broken / path.name, "/linalg.py")

    def run(code, fmu_dir):
        return subprocess.run([sys.executable, "-c", code.format(root=str(root), scenario=scenario), str(fmu_dir),
                               str(tmp_path / "out")], capture_output=True, text=True, timeout=300)
    r = run(HOST_FIRST, next(iter(fmu_paths.values())).parent)
    assert r.returncode == 0 and r.stdout.split() == ["ran", "20"], r.stderr[-2000:]
    r = run(HOST_FIRST, broken)
    assert r.returncode != 0 and "SimulationError" in r.stderr and "failed in instantiate" in r.stderr
    assert "cannot import name 'linalg'" in r.stderr, r.stderr[-2000:]
    r = run(FMU_FIRST, next(iter(fmu_paths.values())).parent)
    assert r.returncode == 0, r.stderr[-2000:]
    assert [Path(p) for p in r.stdout.split()] == [root / "cmgphysics" / "__init__.py", root / "fmus" / "base.py"]
