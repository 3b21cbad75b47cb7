"""The compiled kernels (fmus/native/kernels.c) against the Python kernels they repeat (fmus/kernels.py).

(Checked here on CPython 3.11, 3.12 and 3.13, whose sum() of floats differ: kernels.c's py_sum follows
the one that loads it.)

Every shipped scenario is run twice through the built FMUs, once with the compiled kernels and once with
``CMGSIM_KERNELS=python``; result.csv must come out byte for byte the same (the kernels perform the
Python kernels' operations in the same order, kernels.c's header), or the run fail with the same message.
The instances are checked to have bound the compiled kernels, so that the comparison is not between two
Python runs.
"""
import gc
import warnings
import zipfile

import pytest

from fmus.kernels import COMPILED_LAWS, LIBRARY_NAME, ODSR, SWITCH
from support import MODELS, SCEN, Slave

#: simulated seconds of each scenario compared (the whole run where it is shorter)
STOP = 3.0

def _choose(monkeypatch, kernels: str):
    """The compiled kernels ("compiled") or the Python ones ("python") from now on."""
    if kernels == "python":
        monkeypatch.setenv(SWITCH, "python")
    else:
        monkeypatch.delenv(SWITCH, raising=False)


def _run(scenario, out, fmu_dir, monkeypatch, kernels: str, overrides=()):
    """(result.csv's bytes, or the error's message) of the first STOP seconds of a scenario."""
    from orchestrator.run import run_scenario
    _choose(monkeypatch, kernels)
    try:
        run_scenario(scenario, list(overrides), out_dir=out, fmu_dir=fmu_dir, rebuild=False, figures=False,
                     compare_reference=False, stop_time=STOP)
    except Exception as exc:          # noqa: BLE001 -- a failing run must fail the same way in both
        return f"{type(exc).__name__}: {exc}".replace(str(out), "OUT")
    return (out / "result.csv").read_bytes()


@pytest.mark.parametrize("scenario", sorted(SCEN.glob("*.toml")), ids=lambda p: p.stem)
def test_compiled_and_python_kernels_give_the_same_run(scenario, tmp_path, fmu_dir, monkeypatch):
    compiled = _run(scenario, tmp_path / "compiled", fmu_dir, monkeypatch, "compiled")
    python = _run(scenario, tmp_path / "python", fmu_dir, monkeypatch, "python")
    assert isinstance(compiled, bytes) == isinstance(python, bytes), (compiled, python)
    assert compiled == python


#: compiled laws no shipped scenario runs, with the scenario that runs them here (the o-DSR weights are
#: Valk et al.'s for an x-axis request, as valk2018_x_torque.toml's comment gives them)
OTHER_LAWS = {"odsr_valk2018": ("valk2018_x_torque", [("steering.law", 7),
                                                      ("steering.odsr_weights", [1e-3, 0.1, 0.1, 0.1])]),
              "odsr_roof6": ("roof6_slew", [("steering.law", 7)]),
              "gsr_rest_to_rest": ("rest_to_rest", [("steering.law", 2)]),
              # the thesis's simulation II, where law 3 stalls at a singularity of J_e
              "extended_jacobian_sim2": ("sim2_switching_torque", [("steering.law", 3)]),
              "extended_jacobian_rest_to_rest": ("rest_to_rest", [("steering.law", 3)]),
              "local_gradient_sim1": ("sim1_constant_torque", [("steering.law", 5)]),
              "local_gradient_roof6": ("roof6_slew", [("steering.law", 5)]),
              "sda_rest_to_rest": ("rest_to_rest", [("steering.law", 6)]),
              "sda_roof6": ("roof6_slew", [("steering.law", 6)]),
              "sda_sim2": ("sim2_switching_torque", [("steering.law", 6)]),
              # DSEA (the default law) where the shipped scenarios name another: open loop through the
              # singularity of simulation II, and a gimbal failing mid-slew (the Python steps from then
              # on, with the memory the compiled steps left)
              "dsea_sim2": ("sim2_switching_torque", [("steering.law", 8)]),
              "dsea_cmg_failure": ("cmg_failure", [("steering.law", 8)]),
              "dsea_rest_to_rest": ("rest_to_rest", [("steering.law", 8)])}


@pytest.mark.parametrize("case", sorted(OTHER_LAWS))
def test_compiled_and_python_kernels_give_the_same_run_of_the_other_laws(case, tmp_path, fmu_dir, monkeypatch):
    scenario, overrides = OTHER_LAWS[case]
    compiled = _run(SCEN / f"{scenario}.toml", tmp_path / "compiled", fmu_dir, monkeypatch, "compiled", overrides)
    python = _run(SCEN / f"{scenario}.toml", tmp_path / "python", fmu_dir, monkeypatch, "python", overrides)
    assert isinstance(compiled, bytes), compiled
    assert compiled == python


def _reference(scenario, out, fmu_dir, monkeypatch, kernels: str):
    """(the monolithic reference's result.csv, or why the scenario has none) of the first STOP seconds."""
    from orchestrator.monolithic import reference_scenario
    from orchestrator.scenario import ScenarioError
    _choose(monkeypatch, kernels)
    try:
        reference_scenario(scenario, out_dir=out, fmu_dir=fmu_dir, stop_time=STOP, figures=False, rebuild=False)
    except ScenarioError as exc:
        return str(exc)
    return (out / "result.csv").read_bytes()


@pytest.mark.parametrize("scenario", sorted(SCEN.glob("*.toml")), ids=lambda p: p.stem)
def test_compiled_and_python_loops_give_the_same_reference(scenario, tmp_path, fmu_dir, monkeypatch):
    """The monolithic reference (cmgphysics.simulate) in the loops compiled in the FMUs' kernels (the laws
    of COMPILED_LAWS, without disturbance or commanded target) and in Python: the same bytes."""
    compiled = _reference(scenario, tmp_path / "compiled", fmu_dir, monkeypatch, "compiled")
    python = _reference(scenario, tmp_path / "python", fmu_dir, monkeypatch, "python")
    assert compiled == python


def _slaves(model: str, instance: str) -> list:
    """The slave objects of a model's instance that this process holds (pythonfmu keeps them behind its
    C++ wrapper)."""
    return [o for o in gc.get_objects()
            if type(o).__name__ == model and hasattr(o, "_kernel_step") and o.instance_name == instance]


@pytest.mark.parametrize("kernels", ["compiled", "python"])
def test_the_fmus_bind_the_kernels_they_ship(kernels, fmu_paths, monkeypatch):
    """Each FMU carries the compiled kernels beside its bundled fmus/kernels.py; an instance binds them
    (for every law: COMPILED_LAWS is the registry), and none with CMGSIM_KERNELS=python."""
    _choose(monkeypatch, kernels)
    from orchestrator.reference import compiled_reference
    for model in MODELS:
        with zipfile.ZipFile(fmu_paths[model]) as z:
            assert sum(n.endswith(f"/{LIBRARY_NAME}") for n in z.namelist()) == 1, model
    # the monolithic reference loads the CmgArray FMU's kernels for its loops
    assert (compiled_reference(fmu_paths["CmgArray"]) is not None) == (kernels == "compiled")
    from cmgphysics.steering import LAWS
    assert COMPILED_LAWS == set(LAWS)
    laws = {"SteeringLaw": sorted(LAWS)}
    for model in MODELS:
        for law in laws.get(model, [None]):
            slave, held = Slave(fmu_paths[model], {} if law is None else {"law": law}), []
            try:
                slave.fmu.enterInitializationMode()
                slave.fmu.exitInitializationMode()
                held = _slaves(model, f"test{Slave.count}")
                assert len(held) == 1, (model, len(held))
                bound = held[0]._kernel_step is not None
                assert bound == (kernels == "compiled" and law in (None, *COMPILED_LAWS)), (model, law)
            finally:
                slave.close()
                del held


def test_a_build_without_a_compiler_warns_and_its_fmus_run_the_python_kernels(tmp_path, fmu_dir, monkeypatch):
    """No C compiler: the build says what the FMUs lose and still succeeds; the FMUs carry no compiled
    kernels and give the run the FMUs with them give."""
    from orchestrator.build import build_fmus
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        built = build_fmus(tmp_path / "fmus")
    messages = " ".join(str(w.message) for w in caught)
    assert "compiled kernels (kernels.c)" in messages and "Python kernels only" in messages, messages
    for path in built.values():
        with zipfile.ZipFile(path) as z:
            assert not any(n.endswith(LIBRARY_NAME) for n in z.namelist())
    scenario = SCEN / "rest_to_rest.toml"
    without = _run(scenario, tmp_path / "without", tmp_path / "fmus", monkeypatch, "compiled")
    shipped = _run(scenario, tmp_path / "with", fmu_dir, monkeypatch, "compiled")
    assert isinstance(without, bytes) and without == shipped


def test_the_compiled_laws_codes_are_the_registrys():
    """kernels.c names each law it compiles by its code (#define LAW_...): the codes of
    cmgphysics.steering.LAWS, and exactly the laws of COMPILED_LAWS."""
    import re

    from cmgphysics.steering import LAW_NAMES
    from orchestrator.build import KERNELS_SOURCE
    defined = {name: int(code) for name, code in
               re.findall(r"^#define LAW_(\w+) (\d+)$", KERNELS_SOURCE.read_text(encoding="utf-8"), re.M)}
    registry = {"PSEUDOINVERSE": "pseudoinverse", "SR": "sr_inverse", "GSR": "gsr_inverse",
                "EXTENDED_JACOBIAN": "extended_jacobian", "SCALED_NULL_MOTION": "scaled_null_motion",
                "LOCAL_GRADIENT": "local_gradient", "SDA": "sda", "ODSR": "odsr", "DSEA": "dsea",
                "PREDICTIVE": "predictive"}
    assert {name: LAW_NAMES[registry[name]] for name in defined} == defined
    assert set(defined.values()) == COMPILED_LAWS and ODSR == LAW_NAMES["odsr"]


def test_the_compiled_laws_constants_are_the_pythons():
    """kernels.c repeats some constants of the Python kernels as #defines; they must be the same numbers."""
    import re

    import math

    from cmgphysics import dsea, envelope, linalg, steering
    from orchestrator.build import KERNELS_SOURCE
    defined = dict(re.findall(r"^#define (\w+) (\S+)", KERNELS_SOURCE.read_text(encoding="utf-8"), re.M))
    python = {"JACOBI_TOL": linalg.JACOBI_TOL, "JACOBI_SWEEPS": linalg.JACOBI_SWEEPS,
              "OPTIMALITY_STEP": steering.OPTIMALITY_STEP, "JE_COND_MAX": steering.JE_COND_MAX,
              "INVERSE_FLOOR": dsea.INVERSE_FLOOR, "ANTI_SATURATION_REL": dsea.ANTI_SATURATION_REL,
              "PREDICTION_STEPS_MAX": steering.PREDICTION_STEPS_MAX,
              "PREDICTION_COMMITS_MAX": steering.PREDICTION_COMMITS_MAX, "ENV_TWO_PI": 2 * math.pi,
              **{f"ENV_{name}": getattr(envelope, name) for name in (
                  "ROOT_TOL", "CONVERGED", "COARSE_ITERATIONS", "FINE_ITERATIONS", "CANDIDATE_TOL", "DEDUPLICATE",
                  "HULL_RTOL", "PARALLEL_TOL")}}
    assert {name: float(defined[name]) for name in python} == python


def _steering_run(monkeypatch, choice: str, law: int, key: str, seed: int, steps: int = 400):
    """(every output and memory after every step, the instance bound compiled kernels) of a SteeringLaw of
    geometry key stepped in-process (no FMI) with ``CMGSIM_KERNELS`` = choice: random requests and gimbal
    angles (some near the zero-momentum start and its singular neighbours), a gimbal failed for a while
    (the Python steps then, with the memory the compiled ones left), and a saved FMU state restored and the
    same steps re-run, through JSON as the FMU keeps it."""
    import numpy as np

    from fmus.steering.steering_fmu import slave_for
    monkeypatch.setenv(SWITCH, choice)
    slave = slave_for(key)(instance_name=f"inproc-{choice}-{law}-{key}")
    vr = {v.name: k for k, v in slave.vars.items()}
    n = slave.GEOMETRY.n
    names = [f"gimbal_rate_cmd[{i}]" for i in range(1, n + 1)] + ["m", "det_Je"] + \
        [f"torque_out[{i}]" for i in range(1, 4)]
    outs = [vr[x] for x in names]
    ins = [vr[f"torque_cmd[{i}]"] for i in range(1, 4)] + [vr[f"gimbal_angle[{i}]"] for i in range(1, n + 1)]
    slave.set_integer([vr["law"]], [law])
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    rng = np.random.default_rng(seed)
    sigma, rows, dt, saved = np.zeros(n), [], 0.01, None
    for k in range(steps):
        if k == steps // 2:
            saved = slave._fmu_state_to_bytes(slave._get_fmu_state())
        if k == steps // 2 + 40:
            slave._set_fmu_state(slave._fmu_state_from_bytes(saved))
            sigma = np.array(slave.v["gimbal_angle"])
        tau = rng.normal(size=3) * (1e-5 if k % 97 == 5 else 1.0)           # sometimes below dsea_tau_min
        failed = 40 <= k < 60
        slave.set_boolean([vr["failed[2]"]], [failed])
        slave.set_real(ins, tau.tolist() + sigma.tolist())
        rate = slave.get_real(outs)[:n]
        slave.do_step(k * dt, dt)
        rows.append(slave.get_real(outs) + [slave._memory, slave._pending])
        sigma = sigma + dt * np.asarray(rate) + (rng.normal(size=n) * 0.05 if k % 50 == 0 else 0.0)
    return rows, slave._kernel_step is not None


@pytest.mark.parametrize("law, key", [(law, key) for law in (6, 8) for key in ("pyramid4", "roof6", "pyramid6")]
                         + [(9, "pyramid4")])
def test_compiled_and_python_sda_dsea_and_predictive_agree_in_process(law, key, fmu_paths, monkeypatch):
    """SDA, DSEA and the predictive law, compiled and in Python, step for step in one process: the same outputs
    to the bit and the same memory (DSEA's signs and secondary rates, committed and pending), across a decline
    to the Python kernels (a failed gimbal) and a restored FMU state.  The predictive law (pyramid only: it
    refuses more null directions) runs fewer steps: each Python evaluation predicts 1000 steps."""
    from pathlib import Path

    from orchestrator.fmi import unzipped
    library = next(Path(unzipped(fmu_paths["SteeringLaw"]), "resources").rglob(LIBRARY_NAME))
    steps = 100 if law == 9 else 400
    compiled, bound = _steering_run(monkeypatch, str(library), law, key, seed=law, steps=steps)
    python, unbound = _steering_run(monkeypatch, "python", law, key, seed=law, steps=steps)
    assert bound and not unbound
    assert repr(compiled) == repr(python)           # repr: exact, and NaN (det_Je of six gimbals) equal to NaN
    if law == 8:        # the memory was used: secondary rates on some steps, and some signs kept
        assert any(row[-2] is not None for row in compiled) and any(row[-1] is None for row in compiled)


def _envelope_kernels(fmu_paths, monkeypatch):
    """kernels.c's envelope search as the CmgArray FMU ships it (orchestrator.results.envelope_distance)."""
    from fmus.kernels import EnvelopeKernels
    from orchestrator.fmi import shipped_kernels
    monkeypatch.delenv(SWITCH, raising=False)
    lib = shipped_kernels(fmu_paths["CmgArray"])
    assert lib is not None and hasattr(lib, "envelope_ray")
    return EnvelopeKernels(lib)


def test_compiled_and_python_envelope_searches_agree(fmu_paths, monkeypatch):
    """The envelope's distance along a ray, compiled (kernels.c's envelope_ray) and in Python
    (cmgphysics.envelope.ray_point): the same t (to 1e-12 of sum h_i: both follow the same operations,
    bit for bit where numpy's cos and sin are libm's), the same singular direction and the same kind, for
    every geometry of the registry, with equal and unequal wheels, with and without failed gimbals'
    momentum (an offset breaks the sign symmetry of the patterns), in dimples (where every pattern is
    searched), on faces and elsewhere; and it is what radial_extent gives with the compiled kernels."""
    import numpy as np

    from cmgphysics import envelope
    from cmgphysics.kinematics import GEOMETRIES
    K = _envelope_kernels(fmu_paths, monkeypatch)
    rng = np.random.default_rng(2812)
    kinds = {"face": 0, "dimple": 0}
    for key in sorted(GEOMETRIES):
        n = GEOMETRIES[key].n
        for wheels in (np.ones(n), np.linspace(0.7, 1.6, n)):
            arr = GEOMETRIES[key].array(wheels)
            scale = float(np.sum(arr.w))
            directions = [rng.normal(size=3) for _ in range(12)] + [arr.axes[:, 0], arr.axes[:, 0] + 0.01]
            for j, d in enumerate(directions):
                offset = rng.normal(size=3) * 0.2 * scale if j % 3 == 2 else None
                envelope._CACHE.clear()
                try:
                    p = envelope.ray_point(arr, d, offset)
                except ValueError:          # the ray meets nothing: the compiled search declines
                    p = None
                dd, shift, _ = envelope._ray(arr, d, offset)
                got = K.ray(dd, shift, *envelope._search_inputs(arr.w.tobytes(), arr.axes.tobytes(), n))
                if p is None:
                    assert got is None, (key, j)
                    continue
                t, u, face = got
                assert abs(t - p.t) <= 1e-12 * scale, (key, j, t, p.t)
                assert np.allclose(u, p.u, atol=1e-9) and face == p.face, (key, j, u, p.u)
                envelope._COMPILED.clear()
                assert envelope.radial_extent(arr, d, offset, compiled=K) == t
                kinds["face"] += face
                kinds["dimple"] += t < (1 - 1e-6) * envelope.hull_radial_extent(arr, d, shift)
    assert kinds["face"] > 0 and kinds["dimple"] > 0, kinds       # both of the searches' other paths ran


def test_the_compiled_envelope_search_declines_where_the_python_says_why(fmu_paths, monkeypatch):
    """A ray that meets no momentum of the set: the compiled search declines and radial_extent raises the
    Python's error (tests/physics/test_envelope.py's ray)."""
    import numpy as np

    from cmgphysics.envelope import radial_extent
    from cmgphysics.kinematics import GEOMETRIES
    K = _envelope_kernels(fmu_paths, monkeypatch)
    arr = GEOMETRIES["pyramid3"].array(np.linspace(0.7, 1.6, 3))
    with pytest.raises(ValueError, match="meets no momentum"):
        radial_extent(arr, [0.63038313, 0.50834894, -0.58668429], compiled=K)
