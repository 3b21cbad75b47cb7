"""FMI 2.0 rules an importing tool relies on, checked on each built FMU by reading its XML ourselves
(independently of fmpy's validator) and by probing the running FMU: the three, and the CmgArray and
SteeringLaw of another array (support.ARRAY_MODELS), which are models of their own."""
import zipfile
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from support import ALL_MODELS, MODELS, Slave

#: legal (causality, variability, initial) of FMI 2.0 section 2.2.7, for the causalities we use;
#: None means the attribute is absent, which for inputs is required
LEGAL = {
    ("parameter", "fixed", "exact"), ("parameter", "tunable", "exact"),
    ("input", "continuous", None), ("input", "discrete", None),
    ("output", "continuous", "calculated"), ("output", "continuous", "exact"), ("output", "continuous", "approx"),
    ("output", "discrete", "calculated"), ("output", "discrete", "exact"), ("output", "discrete", "approx"),
}


def model_description(path):
    with zipfile.ZipFile(path) as z:
        return ET.fromstring(z.read("modelDescription.xml"))


@pytest.mark.parametrize("model", ALL_MODELS)
def test_names_references_and_attribute_combinations(all_fmu_paths, model):
    root = model_description(all_fmu_paths[model])
    svs = root.find("ModelVariables").findall("ScalarVariable")
    names = [sv.get("name") for sv in svs]
    vrs = [(sv[0].tag, sv.get("valueReference")) for sv in svs]
    assert len(set(names)) == len(names) and len(set(vrs)) == len(vrs)
    units = {u.get("name") for u in root.find("UnitDefinitions")}
    for sv in svs:
        combo = (sv.get("causality"), sv.get("variability"), sv.get("initial"))
        assert combo in LEGAL, (sv.get("name"), combo)
        typ = sv[0]
        needs_start = combo[0] in ("input", "parameter") or combo[2] in ("exact", "approx")
        assert ("start" in typ.attrib) == needs_start, sv.get("name")
        if typ.tag == "Real":
            assert typ.get("unit") in units
        else:
            assert sv.get("variability") != "continuous"


@pytest.mark.parametrize("model", ALL_MODELS)
def test_model_structure_is_complete(all_fmu_paths, model):
    root = model_description(all_fmu_paths[model])
    svs = root.find("ModelVariables").findall("ScalarVariable")
    by_index = {i: sv for i, sv in enumerate(svs, start=1)}
    outputs = {i for i, sv in by_index.items() if sv.get("causality") == "output"}
    ms = root.find("ModelStructure")
    listed = [u for u in ms.find("Outputs")]
    assert {int(u.get("index")) for u in listed} == outputs and len(listed) == len(outputs)
    for u in listed:
        deps = [int(d) for d in u.get("dependencies").split()]
        kinds = u.get("dependenciesKind").split()
        assert len(deps) == len(kinds)
        assert all(by_index[d].get("causality") == "input" for d in deps)
    calculated = {i for i in outputs if by_index[i].get("initial") == "calculated"}
    assert {int(u.get("index")) for u in ms.find("InitialUnknowns")} == calculated


def _base(model):
    """CmgArray for CmgArray_roof6: the model of another array is probed as its base model is."""
    from orchestrator.reference import base_model
    return base_model(model)


def _perturbations(model):
    return {
        "CmgArray": {"gimbal_rate_cmd[1]": 0.3, "gimbal_rate_cmd[3]": -0.2},
        "SteeringLaw": {"torque_cmd[1]": 0.2, "gimbal_angle[2]": 0.3},
        "Spacecraft": {"h_cmg[2]": 0.4, "torque_cmg[1]": 0.1},
    }[_base(model)]


@pytest.mark.parametrize("model", ALL_MODELS)
def test_declared_dependencies_match_the_running_fmu(all_fmu_paths, model):
    """Changing an input without a step moves exactly the outputs that declare a dependency on it."""
    root = model_description(all_fmu_paths[model])
    svs = root.find("ModelVariables").findall("ScalarVariable")
    name_of = {i: sv.get("name") for i, sv in enumerate(svs, start=1)}
    declared = {name_of[int(u.get("index"))]: {name_of[int(d)] for d in u.get("dependencies").split()}
                for u in root.find("ModelStructure").find("Outputs")}
    s = Slave(all_fmu_paths[model], {"q0[1]": 0.9, "q0[2]": 0.3, "omega0[1]": 0.1} if _base(model) == "Spacecraft" else {})
    s.fmu.enterInitializationMode()
    s.fmu.exitInitializationMode()
    s.fmu.doStep(0.0, 0.1)
    outs = list(declared)
    for inp, value in _perturbations(model).items():
        before = s.get(outs)
        s.set({inp: value})
        after = s.get(outs)
        moved = {o for o, a, b in zip(outs, after, before) if a != b}
        claims = {o for o in outs if inp in declared[o]}
        assert moved <= claims, (inp, moved - claims)     # no undeclared feedthrough
        assert bool(moved) == bool(claims), inp            # and a declared one is real
    s.close()


@pytest.mark.parametrize("model", ALL_MODELS)
def test_variable_communication_steps_are_honoured(all_fmu_paths, model):
    """canHandleVariableCommunicationStepSize: uneven steps give what the even ones do at shared points."""
    root = model_description(all_fmu_paths[model])
    assert root.find("CoSimulation").get("canHandleVariableCommunicationStepSize") == "true"
    start = {"CmgArray": {"gimbal_bandwidth": 8.0}, "SteeringLaw": {"law": 2},
             "Spacecraft": {"omega0[1]": 0.1, "omega0[2]": -0.05, "omega0[3]": 0.2}}[_base(model)]
    # inputs held over a step must be consistent for the result not to depend on where steps fall:
    # for the spacecraft a constant CMG momentum with zero CMG torque
    inputs = {"h_cmg[2]": 0.4} if _base(model) == "Spacecraft" else _perturbations(model)
    uneven = np.array([0.013, 0.05, 0.0071, 0.1, 0.0299, 0.05, 0.25])      # sums to 0.5
    results = []
    for steps in (np.full(50, 0.01), uneven):
        s = Slave(all_fmu_paths[model], start)
        s.fmu.enterInitializationMode()
        s.set(inputs)
        s.fmu.exitInitializationMode()
        t = 0.0
        for h in steps:
            s.fmu.doStep(t, h)
            t += h
        results.append(s.outputs())
        s.close()
    even, varied = results
    if _base(model) == "CmgArray":        # exact solution of the rate loop: step-size independent to rounding
        assert np.allclose(even, varied, rtol=0, atol=1e-12)
    elif _base(model) == "SteeringLaw":   # stateless but for the GSR dither time
        # (det_Je is NaN for six gimbals, where the law defines none: the same NaN both ways)
        assert np.allclose(even, varied, rtol=0, atol=1e-12, equal_nan=True)
    else:                          # RK4 with internal steps <= 5 ms: agree to its accuracy
        assert np.allclose(even, varied, rtol=0, atol=1e-8)


@pytest.mark.parametrize("model", ALL_MODELS)
def test_bounds_of_the_interface_table_are_declared_as_min_and_max(all_fmu_paths, model):
    """Each bounded row gives every element its min and max (nothing else has any), the start values lie
    within, and where the bound itself is refused (FMI 2.0's min and max are inclusive) the description
    says so."""
    from orchestrator.build import spec_of
    rows = {v.name: v for v in spec_of(model).slave_class().INTERFACE}
    for sv in model_description(all_fmu_paths[model]).find("ModelVariables").findall("ScalarVariable"):
        var, typ = rows[sv.get("name").split("[")[0]], sv[0]
        for attr, bound in (("min", var.low), ("max", var.high)):
            assert typ.get(attr) == (None if bound is None else repr(bound).removesuffix(".0")), (sv.get("name"), attr)
        bounded = var.low is not None or var.high is not None
        if bounded:
            start = float(typ.get("start"))
            assert var.low is None or (start > var.low if var.strict else start >= var.low), sv.get("name")
            assert var.high is None or (start < var.high if var.strict else start <= var.high), sv.get("name")
        assert ("excluded" in sv.get("description")) == (bounded and var.strict), sv.get("name")


def test_the_physical_bounds_and_the_steering_registry_s(fmu_paths):
    """The bounds the model descriptions carry: the physics' own, and the steering parameters' from
    cmgphysics.steering.PARAMETERS, the law's codes from LAWS."""
    import math
    from fmpy import read_model_description
    from cmgphysics.steering import LAWS, PARAMETERS
    declared = {(model, v.name): (v.min, v.max) for model in MODELS
                for v in read_model_description(str(fmu_paths[model])).modelVariables}
    expected = {("CmgArray", "h_wheel[4]"): ("0", None), ("CmgArray", "skew_angle"): ("0", repr(math.pi / 2)),
                ("CmgArray", "gimbal_rate_max"): ("0", None), ("CmgArray", "gimbal_bandwidth"): ("0", None),
                ("CmgArray", "gimbal_angle0[1]"): (None, None), ("CmgArray", "gimbal_rate_cmd[1]"): (None, None),
                ("SteeringLaw", "law"): ("0", str(max(LAWS))), ("SteeringLaw", "h_wheel[1]"): ("0", None),
                ("SteeringLaw", "skew_angle"): ("0", repr(math.pi / 2)),
                ("Spacecraft", "k"): ("0", None), ("Spacecraft", "K[3]"): ("0", None),
                ("Spacecraft", "I[1,2]"): (None, None), ("Spacecraft", "q0[1]"): (None, None)}
    for par in PARAMETERS:
        name = f"{par.name}[1]" if par.per_gimbal else par.name
        expected["SteeringLaw", name] = (None if par.low is None else repr(par.low).removesuffix(".0"), None)
    assert {k: declared[k] for k in expected} == expected
