"""Arrays other than the default pyramid: a scenario picks one once ([array] geometry), the run uses its
FMUs (CmgArray_<key>, SteeringLaw_<key>), and FMUs built for different arrays are refused before anything
runs, naming both and what differs."""
from __future__ import annotations

import math

import numpy as np
import pytest

from cmgphysics.kinematics import GEOMETRIES
from cmgphysics.measures import manipulability
from support import ARRAYS, SCEN, cmgsim

OPEN_LOOP = """
connections = ["steering.gimbal_rate_cmd -> cmg.gimbal_rate_cmd", "cmg.gimbal_angle -> steering.gimbal_angle"]
[experiment]
stop_time = 0.1
step = 0.01
[fmus]
cmg = "{cmg}"
steering = "{steering}"
{array}
[inputs]
"steering.torque_cmd" = [0.1, 0.0, 0.0]
"cmg.failed" = {failed}
"steering.failed" = {failed}
"""


def scenario(tmp_path, cmg, steering, n, array=""):
    path = tmp_path / "scenario.toml"
    path.write_text(OPEN_LOOP.format(cmg=cmg, steering=steering, array=array,
                                     failed="[" + ", ".join(["false"] * n) + "]"))
    return path


def wiring(path, fmu_dir, overrides=()):
    from orchestrator.scenario import load_scenario
    from orchestrator.wiring import Wiring
    return Wiring(load_scenario(path), fmu_dir, list(overrides))


def test_one_entry_picks_the_array_for_the_cmg_and_its_steering_law(fmu_dir):
    sim = wiring(SCEN / f"{ARRAYS[0]}_slew.toml", fmu_dir)
    assert sim.models == {"spacecraft": "Spacecraft", "steering": f"SteeringLaw_{ARRAYS[0]}",
                          "cmg": f"CmgArray_{ARRAYS[0]}"}
    n = GEOMETRIES[ARRAYS[0]].n
    for inst in ("cmg", "steering"):        # [array] h_wheel reached both, all six wheels
        assert [sim.params[(inst, f"h_wheel[{i}]")] for i in range(1, n + 1)] == [0.7667] * n


def test_fmus_built_separately_for_different_arrays_are_refused_naming_both(fmu_dir, tmp_path):
    """Same number of gimbals, other unit table (a roof and a pyramid of six, each built on its own), and
    another number of gimbals (the default pyramid's law with the roof): refused before any FMU is loaded."""
    from orchestrator.build import build_fmus
    from orchestrator.scenario import ScenarioError
    roof = build_fmus(tmp_path / "a", [f"CmgArray_{ARRAYS[0]}"])[f"CmgArray_{ARRAYS[0]}"]
    law = build_fmus(tmp_path / "b", ["SteeringLaw_pyramid6"])["SteeringLaw_pyramid6"]
    with pytest.raises(ScenarioError) as info:
        wiring(scenario(tmp_path, roof, law, 6), fmu_dir)
    message = str(info.value)
    assert str(roof) in message and str(law) in message and "unit 1: gimbal axis" in message
    assert "3-pair roof (roof6)" in message and "6-CMG pyramid (pyramid6)" in message
    with pytest.raises(ScenarioError, match="4 gimbals against 6"):
        wiring(scenario(tmp_path, fmu_dir / "CmgArray.fmu", fmu_dir / f"SteeringLaw_{ARRAYS[0]}.fmu", 4), fmu_dir)
    # the same array built twice is one array
    again = build_fmus(tmp_path / "c", [f"SteeringLaw_{ARRAYS[0]}"])[f"SteeringLaw_{ARRAYS[0]}"]
    assert wiring(scenario(tmp_path, roof, again, 6), fmu_dir).geometries["steering"]["key"] == ARRAYS[0]


def test_array_mistakes_are_named(fmu_dir, tmp_path):
    from orchestrator.scenario import ScenarioError
    with pytest.raises(ScenarioError, match=r"scenario.toml:\d+: \[array\] geometry = 'hexagon' is no array; "
                                            r"choose one of pyramid3"):
        wiring(scenario(tmp_path, "CmgArray", "SteeringLaw", 4, '[array]\ngeometry = "hexagon"'), fmu_dir)
    with pytest.raises(ScenarioError, match="SteeringLaw_pyramid6 is built for the pyramid6 array, but "
                                            "\\[array\\] geometry is 'roof6'"):
        wiring(scenario(tmp_path, "CmgArray", "SteeringLaw_pyramid6", 6, '[array]\ngeometry = "roof6"'), fmu_dir)
    with pytest.raises(ScenarioError, match="--set array.geometry=nope: no such array"):
        wiring(scenario(tmp_path, "CmgArray", "SteeringLaw", 4), fmu_dir, [("array.geometry", "nope")])
    # --set array.geometry picks the models as [array] geometry does
    sim = wiring(scenario(tmp_path, "CmgArray", "SteeringLaw", 6), fmu_dir, [("array.geometry", "pyramid6")])
    assert sim.models == {"cmg": "CmgArray_pyramid6", "steering": "SteeringLaw_pyramid6"}


def test_a_fixed_table_takes_no_skew_angle(tmp_path):
    from orchestrator.build import array_specs, build_fmus
    from orchestrator.scenario import ScenarioError
    folder = tmp_path / "fmus"
    build_fmus(folder, [s.model for s in array_specs("box")])
    path = scenario(tmp_path, "CmgArray", "SteeringLaw", 4, '[array]\ngeometry = "box"\nskew_angle = 0.9')
    with pytest.raises(ScenarioError, match=r"\[array\] skew_angle: cmg \(CmgArray_box\) has no skew_angle: "
                                            r"the 4-CMG box is a fixed table"):
        wiring(path, folder)
    path = scenario(tmp_path, "CmgArray", "SteeringLaw", 4, '[array]\ngeometry = "box"\nh_wheel = [2.0, 2.0, 2.0, 2.0]')
    assert wiring(path, folder).params[("steering", "h_wheel[4]")] == 2.0


def test_a_run_on_another_array_is_scored_and_referenced_with_that_array(fmu_dir, tmp_path):
    """The scores (m_rel) come from the roof's geometry, and the monolithic reference runs the roof."""
    from orchestrator.results import column
    from orchestrator.run import run_scenario
    res = run_scenario(SCEN / f"{ARRAYS[0]}_slew.toml", [], tmp_path / "out", fmu_dir=fmu_dir, figures=False,
                       stop_time=1.0, rebuild=False)
    s = res.summary
    assert s["fmus"]["cmg"] == f"CmgArray_{ARRAYS[0]}" and s["reference"]["available"]
    assert s["reference"]["gimbal_angle_max_rad"] < 1e-2
    array = GEOMETRIES[ARRAYS[0]].array(0.7667)
    sigma = column(res.columns, res.data, "cmg.gimbal_angle")
    assert sigma.shape[1] == array.n
    m_rel = [manipulability(array.jacobian(x)) / 0.7667 ** 3 for x in sigma]
    assert s["min_m_rel"] == pytest.approx(min(m_rel), rel=1e-9)


def test_envelope_array_is_the_array_the_model_was_built_for():
    from orchestrator.results import envelope_array
    applied = {**{f"cmg.h_wheel[{i}]": 1.0 + 0.1 * i for i in range(1, 7)}, "cmg.skew_angle": math.radians(50.0)}
    for key in ("roof6", "pyramid6"):
        got = envelope_array(applied, "cmg", f"CmgArray_{key}")
        want = GEOMETRIES[key].array([1.0 + 0.1 * i for i in range(1, 7)], 50.0)
        np.testing.assert_array_equal(got.jacobian([0.3] * 6), want.jacobian([0.3] * 6))
    box = envelope_array({f"cmg.h_wheel[{i}]": 1.0 for i in range(1, 5)}, "cmg", "CmgArray_box")
    np.testing.assert_array_equal(box.a, GEOMETRIES["box"].array().a)


def test_build_array_names_an_unknown_key():
    r = cmgsim("build", "--array", "hexagon", "--out", "/nonexistent/never")
    assert r.returncode == 2 and "no array 'hexagon'; choose one of pyramid3" in r.stderr


def test_total_momentum_and_scalar_inputs_fit_one_scenario_to_every_array(fmu_dir, tmp_path):
    """scenarios/arrays_constant_torque.toml names no number of gimbals: [array] total_momentum gives each
    of n wheels H / n, a scalar constant input every element."""
    from orchestrator.scenario import ScenarioError
    for key, n in (("pyramid4", 4), ("pyramid6", 6), (ARRAYS[0], 6)):
        sim = wiring(SCEN / "arrays_constant_torque.toml", fmu_dir, [("array.geometry", key)])
        for inst in ("cmg", "steering"):
            assert [sim.params[(inst, f"h_wheel[{i}]")] for i in range(1, n + 1)] == [4.0 / n] * n
        assert sorted(k for k in sim.signals if k[1].startswith("failed")) == sorted(
            (i, f"failed[{j}]") for i in ("cmg", "steering") for j in range(1, n + 1))
        assert all(sim.signals[("cmg", f"failed[{j}]")].at(0.0) == 0.0 for j in range(1, n + 1))
    with pytest.raises(ScenarioError, match="gives h_wheel and total_momentum; give one or the other"):
        wiring(scenario(tmp_path, "CmgArray", "SteeringLaw", 4, "[array]\nh_wheel = [1.0, 1.0, 1.0, 1.0]\n"
                                                                 "total_momentum = 4.0"), fmu_dir)
    with pytest.raises(ScenarioError, match=r"\[array\] total_momentum = -1.0 must be a positive number"):
        wiring(scenario(tmp_path, "CmgArray", "SteeringLaw", 4, "[array]\ntotal_momentum = -1.0"), fmu_dir)


def test_a_sweep_varies_the_array_on_the_same_directions(fmu_dir):
    """sweeps/arrays_equal_momentum.toml: every grid point of a draw has the same torque direction, and
    its run picks its array through --set array.geometry."""
    from orchestrator.content import sweep_content
    from orchestrator.run_list import load_sweep, run_specs
    sw = load_sweep(SCEN.parent / "sweeps" / "arrays_equal_momentum.toml", fmu_dir, rebuild=False)
    keys = ["pyramid4", "pyramid6", "roof6"]
    content = sweep_content(sw.scenario, fmu_dir, keys)
    specs = run_specs(sw, content)[: len(sw.grid_points)]
    arrays = [dict(s["overrides"])["array.geometry"] for s in specs]
    assert sorted(set(arrays)) == keys
    # each run is sent its own array's FMUs (by digest: a worker may share no disk)
    names = {h: p.name for h, p in content.paths.items()}
    for spec, key in zip(specs, arrays):
        suffix = "" if key == "pyramid4" else f"_{key}"
        assert {i: names[h] for i, h in spec["fmus"].items()} == {"cmg": f"CmgArray{suffix}.fmu",
                                                                 "steering": f"SteeringLaw{suffix}.fmu"}
    directions = {tuple(s["inputs"]["steering.torque_cmd"]) for s in specs}
    assert len(directions) == 1 and np.linalg.norm(next(iter(directions))) == pytest.approx(1.0)
    assert "array.geometry" in sw.columns


def test_plan_says_it_is_for_the_pyramid(tmp_path):
    """cmgsim plan traces a one-dimensional null manifold of the built-in pyramid: another array is
    refused, naming the scenario, instead of planned with the pyramid's model."""
    r = cmgsim("plan", scenario(tmp_path, "CmgArray", "SteeringLaw", 6, '[array]\ngeometry = "roof6"'))
    assert r.returncode == 2 and "plan is for the 4-CMG pyramid" in r.stderr and "scenario.toml" in r.stderr
