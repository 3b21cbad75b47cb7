"""The orchestrator end to end: the thesis's four simulations through the FMUs, accuracy, errors."""
import json
from pathlib import Path

import numpy as np
import pytest

from cmgphysics import pyramid
from cmgphysics.singularity import classify, envelope_extent
from orchestrator.results import column
from orchestrator.run import run_scenario

from support import ROOT, SCEN, cmgsim, sweep_runs

BETA = np.deg2rad(54.74)
ELLIPTIC_H = 2 * np.cos(BETA)          # |h| of the elliptic singularity along x, h_w = 1


@pytest.fixture(scope="module")
def runs(fmu_dir, tmp_path_factory):
    cache = {}

    def run(name, law=None, **kw):
        key = (name, law, tuple(sorted(kw.items())))
        if key not in cache:
            over = [("steering.law", law)] if law is not None else []
            out = tmp_path_factory.mktemp(name)
            cache[key] = run_scenario(SCEN / f"{name}.toml", over, out, fmu_dir=fmu_dir, figures=False, **kw)
        return cache[key]
    return run


def h_norm(res):
    return np.linalg.norm(column(res.columns, res.data, "cmg.h"), axis=1)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["sim1_constant_torque", "sim2_switching_torque"])
def test_pseudoinverse_is_trapped_at_the_internal_elliptic_singularity(runs, name):
    res = runs(name, law=0)
    s = res.summary
    # the singular point is met with |h| = 2 cos(beta) h_w, far inside the envelope (3.15 h_w)
    assert s["first_singular_time"] is not None
    assert s["first_singular_h"] == pytest.approx(ELLIPTIC_H, abs=5e-3)
    assert h_norm(res).max() < ELLIPTIC_H + 5e-3        # and the momentum never gets past it
    sigma = column(res.columns, res.data, "cmg.gimbal_angle")[-1]
    assert classify(pyramid(1.0), sigma, rtol=1e-2).kind == "elliptic"
    # the score: one elliptic encounter that lasts to the end; the torque is lost for good on the way
    # in (rate limit), at 35 % of the envelope along x, below the singular point's 37 %
    (e,) = s["encounters"]
    assert e["kind"] == "elliptic" and not e["escaped"] and e["start"] == s["first_singular_time"]
    assert e["duration"] == pytest.approx(s["stop_time"] - e["start"])
    assert s["t_reach_95"] is None and s["goal_met"] is False
    if name == "sim1_constant_torque":
        assert 0.33 < s["envelope_reached"] <= ELLIPTIC_H / envelope_extent(pyramid(1.0), [1, 0, 0]) + 1e-3
        assert s["t_lost_for_good"] <= e["start"] + 0.1


@pytest.mark.slow
@pytest.mark.parametrize("name", ["sim1_constant_torque", "sim2_switching_torque"])
def test_scaled_null_motion_reaches_the_saturation_envelope_first(runs, name):
    res = runs(name, law=4)
    s = res.summary
    hn = h_norm(res)
    h = column(res.columns, res.data, "cmg.h")
    m = column(res.columns, res.data, "steering.m")
    # it passes |h| = 1.155 without a singular point ...
    passed = np.flatnonzero(hn > ELLIPTIC_H + 0.1)[0]
    assert np.min(m[: passed + 1]) > 0.3
    # ... and m only vanishes (if at all) at the envelope: |h| within 1 % of the extent along h
    end = len(hn) - 1 if s["first_singular_time"] is None else int(np.argmax(m < 0.05))
    extent = envelope_extent(pyramid(1.0), h[end])
    assert hn[end] == pytest.approx(extent, rel=1e-2)
    assert hn[end] > 3.0
    # the score: no internal encounter; the envelope along the request is reached
    assert all(e["kind"] == "saturation" for e in s["encounters"])
    assert s["encounter_counts"]["elliptic"] == s["encounter_counts"]["hyperbolic"] == 0
    if name == "sim1_constant_torque":
        assert s["envelope_reached"] > 0.95 and s["t_reach_95"] < 4.0


@pytest.mark.slow
@pytest.mark.parametrize("name", ["rest_to_rest", "motion_to_rest"])
def test_maneuvers_converge_singularity_free(runs, name):
    s = runs(name).summary
    assert s["final_att_error"] < 1e-3                  # rad, after 60 s (measured about 3e-5)
    assert s["first_singular_time"] is None
    # scale-free: m_rel = m / h_ref^3, measured 0.64 (rest-to-rest, h = 1.15), 0.50 (motion-to-rest, h = 2.1)
    # where m itself is 0.98 and 4.6
    assert s["min_m_rel"] > 0.4 and s["min_m_rel"] == pytest.approx(s["min_m"] / s["h_ref"] ** 3, rel=1e-6)
    assert s["encounters"] == [] and s["envelope_reached"] is None and s["goal_met"] is None   # no reach: closed loop
    assert s["momentum_drift"] < 1e-9                   # N.m.s
    assert s["reference"]["available"]
    assert s["reference"]["final_attitude_rad"] < 1e-4


@pytest.mark.slow
def test_cosimulation_error_shrinks_at_least_linearly_with_the_step(runs):
    """Gauss-Seidel at 20, 10 and 5 ms against the monolithic reference, rest-to-rest, 20 s.

    The coupling is first order (inputs held over a step).  Measured: gimbal angles
    4.02e-2, 2.09e-2, 1.07e-2 rad; attitude at 20 s 1.22e-3, 6.15e-4, 3.09e-4 rad
    (observed order 0.95-0.99, the h^2 term has the opposite sign to the h term).
    """
    steps = [0.02, 0.01, 0.005]
    errs = np.array([[runs("rest_to_rest", step=h, stop_time=20.0).summary["reference"][k]
                      for k in ("gimbal_angle_max_rad", "final_attitude_rad")] for h in steps])
    order = np.polyfit(np.log(steps), np.log(errs), 1)[0]
    assert np.all(order > 0.9), order
    assert np.all(errs[1:] < 0.55 * errs[:-1]), errs     # each halving at least nearly halves the error


# ------------------------------------------------------------------ the command line

def write(tmp_path, text, name="bad.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


GOOD = (SCEN / "sim1_constant_torque.toml").read_text()


@pytest.mark.parametrize("edit,expect", [
    (lambda s: s.replace('"cmg.gimbal_angle -> steering.gimbal_angle"', '"cmg.gimbal_anlge -> steering.gimbal_angle"'),
     ["bad.toml:8:", "cmg has no variable 'gimbal_anlge'"]),
    (lambda s: s.replace('"cmg.gimbal_angle -> steering.gimbal_angle"', '"cmg.gimbal_rate_cmd -> steering.gimbal_angle"'),
     ["bad.toml:8:", "cmg.gimbal_rate_cmd[1] is an input, not an output"]),
    (lambda s: s.replace('"cmg.gimbal_angle -> steering.gimbal_angle"', '"cmg.gimbal_angle -> steering.failed"'),
     ["bad.toml:8:", "cmg.gimbal_angle[1] is a Real, steering.failed[1] a Boolean"]),
    (lambda s: s.replace('    "cmg.gimbal_angle -> steering.gimbal_angle",\n', ''),
     ["input steering.gimbal_angle[1] is neither connected nor given a value"]),
    (lambda s: s.replace('"steering.C" = 1.25', '"steering.Cx" = 1.25'), ["bad.toml:", "steering has no variable 'Cx'"]),
    (lambda s: s.replace('step = 0.005', 'step = -0.005'), ["bad.toml:", "step = -0.005 must be positive"]),
    (lambda s: s.replace('[fmus]', '[fmus'), ["not valid TOML"]),
    # the line is that of the key, not the first comment or string that mentions the name
    (lambda s: s.replace('steering = "SteeringLaw"', 'steering = "SteeringLawX"'),
     ["bad.toml:18:", "instance steering: no FMU at"]),
])
def test_scenario_mistakes_are_one_line_errors_with_exit_status_2(tmp_path, fmu_dir, edit, expect):
    p = write(tmp_path, edit(GOOD))
    r = cmgsim("run", p, "--fmus", fmu_dir, "--out", tmp_path / "out")
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    for e in expect:
        assert e in r.stderr
    assert not (tmp_path / "out" / "result.csv").exists()     # nothing was simulated


def test_set_of_a_non_parameter_is_refused(tmp_path, fmu_dir):
    r = cmgsim("run", SCEN / "sim1_constant_torque.toml", "--set", "cmg.gimbal_angle=1,2,3,4",
               "--fmus", fmu_dir, "--out", tmp_path)
    assert r.returncode == 2 and "--set cmg.gimbal_angle: cmg.gimbal_angle[1] is an output, not a parameter" in r.stderr


def test_the_law_is_given_by_name_or_code_alike(fmu_dir):
    from cmgphysics.steering import LAWS
    from orchestrator.scenario import load_scenario, parse_set
    from orchestrator.wiring import Wiring
    scen = load_scenario(SCEN / "sim1_constant_torque.toml")
    for code, law in LAWS.items():
        assert parse_set(f"steering.law={law.name}") == ("steering.law", law.name)
        by_name = Wiring(scen, fmu_dir, [parse_set(f"steering.law={law.name}")])
        by_code = Wiring(scen, fmu_dir, [parse_set(f"steering.law={code}")])
        assert by_name.params[("steering", "law")] == by_code.params[("steering", "law")] == code


def test_a_sweep_file_takes_the_law_by_name_or_code_alike(tmp_path, fmu_dir):
    """[parameters] and [vary] (grid or choice) of a sweep file: a name is its code, in the runs and in
    their law column, through the same resolution as --set."""
    from cmgphysics.steering import LAW_NAMES
    from orchestrator.sweep_file import SweepError, read_sweep

    def specs(body):
        p = write(tmp_path, f'scenario = "{SCEN / "sim1_constant_torque.toml"}"\n' + body, "sweep.toml")
        return sweep_runs(read_sweep(p, fmu_dir, rebuild=False), fmu_dir)[0]
    fixed = specs('[parameters]\n"steering.law" = "dsea"\n[vary]\n"steering.C" = {grid = [1.0, 2.0]}\n')
    assert [(s["law"], dict(s["overrides"])["steering.law"]) for s in fixed] == [(LAW_NAMES["dsea"],) * 2] * 2
    grid = specs('[vary]\n"steering.law" = {grid = ["sda", 0, "odsr"]}\n')
    assert [s["law"] for s in grid] == [LAW_NAMES["sda"], 0, LAW_NAMES["odsr"]]
    assert [dict(s["overrides"])["steering.law"] for s in grid] == [s["law"] for s in grid]
    drawn = specs('runs = 20\n[vary]\n"steering.law" = {distribution = "choice", values = ["dsea", "pseudoinverse"]}\n')
    assert {s["law"] for s in drawn} == {LAW_NAMES["dsea"], 0}
    with pytest.raises(SweepError, match=r"sweep.toml:3: \[vary\] 'steering.law': law = 'dsee' is none of its "
                                         r"choices; did you mean 'dsea'[?] \(choose one of: 0 pseudoinverse"):
        specs('[vary]\n"steering.law" = {grid = ["dsee", 0]}\n')
    with pytest.raises(SweepError, match=r"sweep.toml:3: \[parameters\] 'steering.law': law = 'dsee' is none"):
        specs('[parameters]\n"steering.law" = "dsee"\n')


def test_plan_takes_the_law_by_name_or_code_alike(tmp_path):
    """--law and a scenario's "steering.law" name a law as --set does."""
    from argparse import Namespace

    from orchestrator.cli import build_parser
    from orchestrator.plan import PlanError, problem
    args = build_parser().parse_args(["plan", "--torque", "1", "0", "0", "--law", "dsea"])
    assert problem(args)[1].code == problem(Namespace(**{**vars(args), "law": 8}))[1].code == 8
    named = write(tmp_path, GOOD.replace('"steering.law" = 4 ', '"steering.law" = "odsr" '), "named.toml")
    assert problem(build_parser().parse_args(["plan", str(named)]))[1].name == "odsr"
    with pytest.raises(PlanError, match="--law: law = 'dsee' is none of its choices; did you mean 'dsea'[?] [(]choose one of: 0 pseudoinverse"):
        problem(build_parser().parse_args(["plan", "--torque", "1", "0", "0", "--law", "dsee"]))


def test_reference_takes_the_law_by_name_or_code_alike(tmp_path, capsys):
    from orchestrator.cli import main
    written = []
    for text in ("0", "pseudoinverse"):
        out = tmp_path / text
        assert main(["reference", "sim1", "--set", f"steering.law={text}", "--stop", "0.2", "--out", str(out)]) == 0
        capsys.readouterr()
        written.append((out / "result.csv").read_bytes())
        assert json.loads((out / "summary.json").read_text())["parameters"]["steering.law"] == 0
    assert written[0] == written[1]
    assert main(["reference", "sim1", "--set", "steering.law=99", "--out", str(tmp_path / "99")]) == 2
    assert "error: --set steering.law: steering.law = 99: unknown steering law 99; choose one of: 0 pseudoinverse" \
        in capsys.readouterr().err


def test_an_unknown_law_name_is_refused_with_the_choices(tmp_path, fmu_dir):
    r = cmgsim("run", SCEN / "sim1_constant_torque.toml", "--set", "steering.law=pseudo_inverse",
               "--fmus", fmu_dir, "--out", tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert ("--set steering.law: law = 'pseudo_inverse' is none of its choices; did you mean 'pseudoinverse'? "
            "(choose one of: 0 pseudoinverse, 1 sr_inverse") in r.stderr
    r = cmgsim("run", SCEN / "sim1_constant_torque.toml", "--set", "steering.C=big", "--fmus", fmu_dir,
               "--out", tmp_path)
    assert r.returncode == 2 and "C needs a number, got 'big'" in r.stderr


def test_singularity_commands_take_any_registered_array(tmp_path):
    from cmgphysics.kinematics import GEOMETRIES
    r = cmgsim("singularity", "classify", "--array", "pyramid3", "--sigma", "90,90,-90", "--deg")
    assert r.returncode == 0 and "type elliptic" in r.stdout, r.stderr      # the 3-pyramid's internal point
    r = cmgsim("singularity", "classify", "--sigma", "90,90,-90", "--deg")
    assert r.returncode == 2 and "--sigma needs 4 gimbal angles for the 4-CMG pyramid, got 3" in r.stderr
    r = cmgsim("singularity", "classify", "--array", "hexagon", "--sigma", "0")
    assert r.returncode == 2 and f"choose one of {', '.join(GEOMETRIES)}" in r.stderr
    r = cmgsim("singularity", "envelope", "--array", "roof6", "--out", tmp_path / "roof6.png")
    assert r.returncode == 0 and (tmp_path / "roof6.png").stat().st_size > 10_000, r.stderr


ARRAY_TABLE = "[array]\nh_wheel = [1.0, 1.0, 1.0, 1.0]\n\n"
assert ARRAY_TABLE in GOOD
#: sim1 with the wheels given to the CmgArray only, to each instance on its own, or with a skew in [array]
NO_MODEL = GOOD.replace(ARRAY_TABLE, "").replace("[parameters]\n", '[parameters]\n"cmg.h_wheel" = [1.0, 1.0, 1.0, 1.0]\n')
ONE_SIDED = NO_MODEL.replace('"cmg.h_wheel" = [1.0, 1.0, 1.0, 1.0]', '"cmg.h_wheel" = [1.3, 1.3, 1.3, 1.3]')
EACH_OWN = NO_MODEL.replace("[parameters]\n", '[parameters]\n"steering.h_wheel" = [1.0, 1.0, 1.0, 1.0]\n')
SHARED = GOOD.replace(ARRAY_TABLE, "[array]\nh_wheel = [1.2, 1.2, 1.2, 1.2]\nskew_angle = 0.9\n\n")


def _wired(tmp_path, fmu_dir, text, overrides=()):
    from orchestrator.scenario import load_scenario
    from orchestrator.wiring import Wiring
    return Wiring(load_scenario(write(tmp_path, text, "array.toml")), fmu_dir, list(overrides))


def test_the_array_table_gives_the_geometry_to_the_array_and_to_the_steering_laws_model(tmp_path, fmu_dir):
    w = _wired(tmp_path, fmu_dir, SHARED)
    for inst in ("cmg", "steering"):
        assert [w.params[(inst, f"h_wheel[{i}]")] for i in range(1, 5)] == [1.2] * 4
        assert w.params[(inst, "skew_angle")] == 0.9
    w = _wired(tmp_path, fmu_dir, SHARED, [("array.h_wheel", [2.0, 2.0, 2.0, 2.0])])     # --set array.h_wheel
    assert {w.params[(i, "h_wheel[3]")] for i in ("cmg", "steering")} == {2.0}
    assert w.warnings == []
    # a deliberate mismatch: each instance given its own value
    w = _wired(tmp_path, fmu_dir, EACH_OWN, [("cmg.h_wheel", [1.1, 1.1, 1.1, 1.1])])
    assert (w.params[("cmg", "h_wheel[1]")], w.params[("steering", "h_wheel[1]")]) == (1.1, 1.0)
    assert w.warnings == ["the steering law models another array than the one it steers: "
                          "steering.h_wheel = [1.0, 1.0, 1.0, 1.0] (parameter steering.h_wheel); "
                          "cmg.h_wheel = [1.1, 1.1, 1.1, 1.1] (--set cmg.h_wheel); its torque will not be the one "
                          "requested (give the geometry once, in [array] or with --set array.h_wheel=..., for one array)"]


def test_a_run_whose_steering_law_models_another_array_warns_at_its_start_and_in_its_summary(tmp_path, fmu_dir):
    r = cmgsim("run", write(tmp_path, EACH_OWN), "--set", "cmg.h_wheel=2,2,2,2", "--stop", "0.1", "--fmus", fmu_dir,
               "--out", tmp_path / "out")
    assert r.returncode == 0, r.stderr
    warning = ("the steering law models another array than the one it steers: steering.h_wheel = [1.0, 1.0, 1.0, 1.0] "
               "(parameter steering.h_wheel); cmg.h_wheel = [2.0, 2.0, 2.0, 2.0] (--set cmg.h_wheel)")
    assert r.stderr.startswith(f"cmgsim: WARNING: {warning}")                      # at its start
    assert f"\n  WARNING: {warning}" in r.stdout                                    # and with the summary
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert len(s["warnings"]) == 1 and s["warnings"][0].startswith(warning)
    # the shipped scenarios give the wheels in [array]: a change to one side only is refused
    r = cmgsim("run", SCEN / "rest_to_rest.toml", "--set", "cmg.h_wheel=2,2,2,2", "--fmus", fmu_dir,
               "--out", tmp_path / "refused")
    assert r.returncode == 2 and "the array and its model disagree" in r.stderr, r.stderr


@pytest.mark.parametrize("text,overrides,expect", [
    (ONE_SIDED, (), ["cmg.h_wheel[1] = 1.3 (parameter cmg.h_wheel)", "steering.h_wheel[1] = 1.0 (its FMU's default)"]),
    (SHARED, [("cmg.h_wheel", [2.0, 2.0, 2.0, 2.0])], ["cmg.h_wheel[1] = 2.0 (--set cmg.h_wheel)",
                                                        "steering.h_wheel[1] = 1.2 ([array] h_wheel)"]),
    (SHARED.replace("skew_angle = 0.9", "skew = 0.9"), (), ["unknown key 'skew' in [array]"]),
])
def test_an_array_and_a_model_of_it_that_disagree_by_mistake_are_named(tmp_path, fmu_dir, text, overrides, expect):
    from orchestrator.scenario import ScenarioError
    with pytest.raises(ScenarioError) as info:
        _wired(tmp_path, fmu_dir, text, overrides)
    assert all(e in str(info.value) for e in expect), str(info.value)


def test_non_finite_input_values_are_refused_up_front(tmp_path, fmu_dir):
    text = GOOD.replace('"steering.torque_cmd" = [1.0, 0.0, 0.0]',
                        '"steering.torque_cmd" = {time = [0.0, 0.5], values = [[1.0, 0.0, 0.0], [nan, 0.0, 0.0]]}')
    r = cmgsim("run", write(tmp_path, text), "--fmus", fmu_dir, "--out", tmp_path / "out")
    assert r.returncode == 2 and "input steering.torque_cmd: times and values must be finite" in r.stderr


FAULTY = """
import numpy as np
from fmus.base import CmgSlave, ModelError, Var


class Faulty(CmgSlave):
    description = "test source: a torque request that fails at t = 0.5 s"
    INTERFACE = (Var("tau", "output", [0.0] * 3, "N.m", "request", (3,)),)

    def compute_outputs(self):
        self.v["tau"][:] = [1.0, 0.0, 0.0]

    def advance(self, t, dt):
        if t >= 0.5 - 1e-9:
            raise ModelError("sensor lost at t = %g" % t)
"""


def test_an_fmu_failing_mid_run_names_itself_the_time_and_its_message(tmp_path, fmu_dir):
    from pythonfmu.builder import FmuBuilder
    script = tmp_path / "faulty_fmu.py"
    script.write_text(FAULTY)
    (tmp_path / "pkg" / "fmus").mkdir(parents=True)
    for f in ("__init__.py", "base.py"):
        (tmp_path / "pkg" / "fmus" / f).write_text((ROOT / "fmus" / f).read_text())
    fmu = FmuBuilder.build_FMU(script, dest=tmp_path / "Faulty.fmu", project_files=[tmp_path / "pkg" / "fmus"])
    text = GOOD.replace("[fmus]\n", f'[fmus]\nsrc = "{fmu}"\n').replace(
        'connections = [\n', 'connections = [\n    "src.tau -> steering.torque_cmd",\n').replace(
        '"steering.torque_cmd" = [1.0, 0.0, 0.0]\n', '')
    finished = cmgsim("run", write(tmp_path, text), "--fmus", fmu_dir, "--out", tmp_path / "out", "--stop", "0.25")
    assert finished.returncode == 0, finished.stderr
    before = {p.name: p.read_bytes() for p in (tmp_path / "out").iterdir()}
    r = cmgsim("run", tmp_path / "bad.toml", "--fmus", fmu_dir, "--out", tmp_path / "out")
    assert r.returncode == 1, r.stderr
    assert "FMU src (Faulty) failed in doStep at t = 0.5 s" in r.stderr and "sensor lost at t = 0.5" in r.stderr
    assert f"what it computed is in {tmp_path / 'out' / 'unfinished'}/" in r.stderr
    assert "Traceback" not in r.stderr
    data = np.loadtxt(tmp_path / "out" / "unfinished" / "result.csv", delimiter=",", skiprows=1)
    assert data[-1, 0] == pytest.approx(0.5) and data.shape[0] == 101    # what was computed so far
    # and the finished run before it is as it was
    assert {p.name: p.read_bytes() for p in (tmp_path / "out").iterdir() if p.is_file()} == before
    # a thinned result.csv ends with the last point computed too, between two output intervals
    r = cmgsim("run", tmp_path / "bad.toml", "--fmus", fmu_dir, "--out", tmp_path / "thinned",
               "--output-interval", "0.03")
    assert r.returncode == 1 and "failed in doStep at t = 0.5 s" in r.stderr, r.stderr
    thinned = np.loadtxt(tmp_path / "thinned" / "unfinished" / "result.csv", delimiter=",", skiprows=1)
    assert np.array_equal(thinned, data[[*range(0, 100, 6), 100]], equal_nan=True)     # 0, 0.03, ..., 0.48, then 0.5


TALLY = '''
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real


class Tally(Fmi2Slave):
    """test source: Integer and Boolean outputs (and a Real), from Integer and Boolean inputs"""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.n_in, self.b_in, self.n, self.b, self.x = 0, False, 0, False, 0.0
        for name, kind in (("n_in", Integer), ("b_in", Boolean)):
            self.register_variable(kind(name, causality=Fmi2Causality.input, variability=Fmi2Variability.discrete))
        for name, kind, variability in (("n", Integer, Fmi2Variability.discrete),
                                        ("b", Boolean, Fmi2Variability.discrete),
                                        ("x", Real, Fmi2Variability.continuous)):
            self.register_variable(kind(name, causality=Fmi2Causality.output, variability=variability))

    def do_step(self, t, dt):
        self.n, self.b = self.n_in + 1, not self.b_in
        self.x = 0.5 * self.n
        return True
'''


@pytest.mark.parametrize("master", ["gauss-seidel", "jacobi"])
def test_integer_and_boolean_outputs_are_read_exchanged_and_recorded_as_their_type(tmp_path, fmu_dir, master):
    """src's Integer and Boolean outputs feed dst's inputs; each type goes through its own fmi2Get*
    (read with fmi2GetReal, pythonfmu refuses "n is not of type Real" at set-up)."""
    from pythonfmu.builder import FmuBuilder
    script = tmp_path / "tally.py"
    script.write_text(TALLY)
    fmu = FmuBuilder.build_FMU(script, dest=tmp_path / "Tally.fmu")
    scen = write(tmp_path, f"""
connections = ["src.n -> dst.n_in", "src.b -> dst.b_in"]
[experiment]
stop_time = 0.05
step = 0.01
master = "{master}"
[fmus]
src = "{fmu}"
dst = "{fmu}"
[inputs]
"src.n_in" = 10
"src.b_in" = false
""", "tally.toml")
    res = run_scenario(scen, [], tmp_path / "out", fmu_dir=fmu_dir, figures=False, compare_reference=False)
    last = dict(zip(res.columns, res.data[-1]))
    # src: 10 + 1 and not false; dst: 11 + 1 and not true, from the values src sent
    assert (last["src.n"], last["src.b"], last["src.x"]) == (11.0, 1.0, 5.5)
    dst = tuple(last[f"dst.{n}"] for n in ("n_in", "b_in", "n", "b", "x"))
    assert dst == (11.0, 1.0, 12.0, 0.0, 6.0)
    line = (tmp_path / "out" / "result.csv").read_text().splitlines()[-1]
    assert [float(x) for x in line.split(",")] == list(res.data[-1])


@pytest.fixture(scope="module")
def rest_to_rest_by_master(fmu_dir, tmp_path_factory):
    return {master: run_scenario(SCEN / "rest_to_rest.toml", [], tmp_path_factory.mktemp(master), master=master,
                                 fmu_dir=fmu_dir, figures=False, compare_reference=False, stop_time=10.0)
            for master in ("gauss-seidel", "jacobi")}


@pytest.mark.parametrize("master", ["gauss-seidel", "jacobi"])
def test_every_row_is_one_consistent_point(rest_to_rest_by_master, master):
    """The spacecraft's omega and its input h_cmg in a row are the pair omega was computed from, so the
    momentum |I omega + h_cmg| is conserved to rounding under both masters (Jacobi reported 1.4e-2,
    pairing new inputs with outputs computed from the previous ones).  Under Jacobi a connected
    input is its source's output one row earlier; under Gauss-Seidel the one in the same row."""
    res = rest_to_rest_by_master[master]
    assert res.summary["momentum_drift"] < 1e-13, res.summary["momentum_drift"]
    h_in = column(res.columns, res.data, "spacecraft.h_cmg")
    h_out = column(res.columns, res.data, "cmg.h")
    if master == "jacobi":
        assert np.array_equal(h_in[1:], h_out[:-1]) and np.array_equal(h_in[0], h_out[0])
    else:
        assert np.array_equal(h_in, h_out)


@pytest.mark.parametrize("master", ["gauss-seidel", "jacobi"])
def test_result_csv_holds_every_number_exactly(rest_to_rest_by_master, master):
    """Every line of result.csv is the repr of its row's numbers (an exact round trip), although the
    recorder formats each distinct value of a row once and reuses the text (Recorder.row)."""
    res = rest_to_rest_by_master[master]
    lines = (res.out_dir / "result.csv").read_text().splitlines()
    assert lines[0].split(",") == res.columns
    assert lines[1:] == [",".join(map(repr, row)) for row in res.data.tolist()]


@pytest.mark.parametrize("master,name", [("gauss-seidel", "applied:cmg.gimbal_rate_cmd"),
                                         ("jacobi", "cmg.gimbal_rate_cmd")])
def test_the_rates_the_gimbals_moved_with_are_recorded(rest_to_rest_by_master, master, name):
    """Replaying the recorded gimbal rate commands gives the recorded gimbal angles (ideal rate
    tracking, below the rate limit: sigma(t_k+1) = sigma(t_k) + h cmd, cmd from row k + 1)."""
    res = rest_to_rest_by_master[master]
    t, sigma = res.data[:, 0], column(res.columns, res.data, "cmg.gimbal_angle")
    cmd = column(res.columns, res.data, name)
    replayed = sigma[0] + np.cumsum(np.diff(t)[:, None] * cmd[1:], axis=0)
    assert np.max(np.abs(replayed - sigma[1:])) < 1e-12
    if master == "gauss-seidel":
        assert np.all(np.isnan(cmd[0]))            # no step ended at the first row
        assert not any(c.startswith("applied:") for c in rest_to_rest_by_master["jacobi"].columns)


def test_result_files_and_summary_keys(runs):
    res = runs("sim1_constant_torque")
    cols = res.columns
    assert cols[0] == "time" and "cmg.gimbal_angle[1]" in cols and "steering.torque_cmd[3]" in cols
    with open(res.out_dir / "result.csv") as fh:
        header = fh.readline().strip().split(",")
    assert header == cols
    data = np.loadtxt(res.out_dir / "result.csv", delimiter=",", skiprows=1)
    assert data.shape == (801, len(cols)) and data[-1, 0] == pytest.approx(4.0)
    s = json.loads((res.out_dir / "summary.json").read_text())
    for key in ("stop_time", "steps", "wall_time_s", "min_m", "min_m_rel", "min_m_rel_time", "first_singular_time",
                "first_singular_h", "final_att_error", "momentum_drift", "scenario", "parameters", "h_ref",
                "encounters", "encounter_counts", "torque_err_rms", "torque_err_peak", "time_err_gt_10pct",
                "t_lost_for_good", "envelope_reached", "t_reach_95", "goal_met"):
        assert key in s
    assert s["h_ref"] == 1.0 and s["min_m_rel"] == pytest.approx(s["min_m"], rel=1e-6)   # 1 N.m.s wheels
    assert s["parameters"]["steering.C"] == 1.25 and s["parameters"]["cmg.h_wheel[4]"] == 1.0
    assert s["parameters"]["cmg.gimbal_bandwidth"] == 0.0          # defaults are listed too


def test_rebuild_false_uses_the_fmus_as_they_are(tmp_path, fmu_dir):
    """run_scenario(rebuild=False) neither checks the FMUs against the sources nor builds a missing one
    (a sweep's FMU snapshot must stay as it is while its runs use it)."""
    import os
    import shutil
    from orchestrator.scenario import ScenarioError
    stale = tmp_path / "stale"
    stale.mkdir()
    for f in Path(fmu_dir).glob("*.fmu"):
        shutil.copy2(f, stale / f.name)
        os.utime(stale / f.name, (1.0, 1.0))                 # older than every source: ensure_fmus would rebuild
    before = {f.name: f.read_bytes() for f in stale.glob("*.fmu")}
    res = run_scenario(SCEN / "sim1_constant_torque.toml", out_dir=tmp_path / "out", fmu_dir=stale,
                       stop_time=0.1, figures=False, compare_reference=False, rebuild=False)
    assert res.data[-1, 0] == pytest.approx(0.1)
    assert {f.name: f.read_bytes() for f in stale.glob("*.fmu")} == before
    assert all(f.stat().st_mtime == 1.0 for f in stale.glob("*.fmu"))
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ScenarioError, match=r"sim1_constant_torque\.toml:\d+: instance \w+: no FMU at .*empty"):
        run_scenario(SCEN / "sim1_constant_torque.toml", out_dir=tmp_path / "out2", fmu_dir=empty,
                     stop_time=0.1, figures=False, compare_reference=False, rebuild=False)
    assert not any(empty.iterdir())


@pytest.mark.parametrize("master", ["gauss-seidel", "jacobi"])
def test_skipped_exchanges_do_not_change_the_result(fmu_dir, tmp_path, monkeypatch, master):
    """The master sends an input only when its value changed and reads an instance only when it
    stepped or got a new input (orchestrator/master.py, _Setter and _Reader).  Doing every call
    instead must give the same result.csv, byte for byte, in the failure scenario (a Boolean
    input that changes mid-run) as in the others."""
    from orchestrator import master as m

    def run(out):
        return (run_scenario(SCEN / "cmg_failure.toml", [], out, master=master, fmu_dir=fmu_dir, figures=False,
                             compare_reference=False, stop_time=6.0).out_dir / "result.csv").read_bytes()

    lean = run(tmp_path / "lean")
    calls = {"set": 0, "get": 0}
    setter_call, reader_call = m._Setter.__call__, m._Reader.__call__

    def every_set(self, t):
        for *_, slots in self.groups:                       # forget its inputs: every value is sent
            for i in slots:
                self.inst.sent[i] = None
        calls["set"] += 1
        setter_call(self, t)

    def every_get(self):
        self.seen = None                                    # never skip
        calls["get"] += 1
        reader_call(self)

    monkeypatch.setattr(m._Setter, "__call__", every_set)
    monkeypatch.setattr(m._Reader, "__call__", every_get)
    full = run(tmp_path / "full")
    assert calls["set"] > 0 and calls["get"] > 0
    assert lean == full


@pytest.mark.slow
def test_a_constant_disturbance_fills_the_array_until_it_saturates_and_the_summary_says_when(runs):
    """disturbance_saturation.toml: 0.1 N.m about x while the law holds the identity.  The array absorbs
    the impulse (dh/dt = torque_ext) until |h| meets the envelope along x, at envelope / torque; the
    body meanwhile sits at the offset k bv_e = torque_ext; after saturation the disturbance turns it.
    The momentum balance H_I(t) - H_I(0) = impulse_ext holds throughout."""
    res = runs("disturbance_saturation")
    s, t = res.summary, res.data[:, 0]
    envelope = envelope_extent(pyramid(1.15), [1.0, 0.0, 0.0])             # 3.628 N.m.s
    # measured: saturated at 36.36 s with |h| = 3.6271 N.m.s (envelope / torque = 36.28 s)
    assert s["saturation_time"] == pytest.approx(envelope / 0.1, rel=5e-3)
    assert s["saturation_h"] == pytest.approx(envelope, rel=1e-3)
    assert s["t_lost_for_good"] <= s["saturation_time"] and s["encounters"][0]["kind"] == "saturation"
    att = column(res.columns, res.data, "spacecraft.att_error")
    # before it: the offset 2 asin(torque / k) = 0.1000 rad (measured 0.0991 at 30 s, still settling)
    assert att[np.argmin(np.abs(t - 30.0))] == pytest.approx(2 * np.arcsin(0.1 / 2.0), rel=0.015)
    assert s["completed"] is False and s["final_att_error"] > 0.5          # measured 0.73 rad at 50 s
    # the body turned about x only, so |impulse| = torque x T (measured 5 - 8e-8 N.m.s)
    assert s["external_impulse"] == pytest.approx(0.1 * 50.0, rel=1e-6)
    assert s["momentum_drift"] < 1e-12                                      # N.m.s, measured 3.6e-14
    impulse = column(res.columns, res.data, "spacecraft.impulse_ext")
    k = np.argmin(np.abs(t - 20.0))
    np.testing.assert_allclose(impulse[k], [0.1 * t[k], 0.0, 0.0], rtol=0, atol=2e-3)
    assert s["reference"]["available"]


@pytest.mark.slow
def test_a_commanded_moving_target_is_tracked(runs):
    """tracking.toml: from rest, a target turning about z at 0.05 rad/s through q_target_cmd and
    omega_target.  The body settles onto it, turning with it while the array holds -I_z omega_t, and the
    monolithic reference, given the same inputs, agrees."""
    res = runs("tracking")
    s, t = res.summary, res.data[:, 0]
    att = column(res.columns, res.data, "spacecraft.att_error")
    assert att.max() > 0.05                                   # a real start-up transient (measured 0.060 rad)
    # settled: the error left is one communication step of the target's motion, 0.05 rad/s x 0.01 s = 5e-4
    # rad (the law sees the target set for the step before), plus the table's chords (up to 6.3e-5 rad):
    # measured 4.9e-4 to 5.6e-4 rad from 30 s on
    assert np.all(att[t >= 30.0] < 0.05 * 0.01 + 1e-4)
    assert s["completed"] is True
    h = column(res.columns, res.data, "cmg.h")
    np.testing.assert_allclose(h[-1], [0.0, 0.0, -10.0 * 0.05], rtol=0, atol=1e-3)
    assert s["momentum_drift"] < 1e-12 and s["external_impulse"] == 0.0
    assert s["reference"]["available"] and s["reference"]["final_attitude_rad"] < 1e-3   # measured 3.7e-4


def test_optional_inputs_may_be_left_out_and_keep_their_start_values(tmp_path, fmu_dir):
    """The model descriptions list the inputs whose start value means none (no failure, no disturbance, no
    commanded target); the wiring holds one left out at that value, as if given, and still refuses any
    other input left unconnected, also the optional ones of an FMU that does not list them."""
    import re
    import zipfile
    from orchestrator.fmi import recorded_optional_inputs
    from orchestrator.scenario import ScenarioError, load_scenario
    from orchestrator.wiring import Wiring
    fmus = Path(fmu_dir)
    assert recorded_optional_inputs(fmus / "Spacecraft.fmu") == {"torque_ext", "q_target_cmd", "omega_target"}
    assert recorded_optional_inputs(fmus / "CmgArray.fmu") == recorded_optional_inputs(fmus / "SteeringLaw.fmu") \
        == {"failed"}
    text = (SCEN / "rest_to_rest.toml").read_text()
    assert "spacecraft.torque_ext" not in text and "failed" not in text.split("[parameters]")[1]
    explicit = write(tmp_path, text + '\n[inputs]\n"cmg.failed" = false\n"steering.failed" = false\n'
                     '"spacecraft.torque_ext" = 0.0\n"spacecraft.q_target_cmd" = 0.0\n"spacecraft.omega_target" = 0.0\n',
                     "explicit.toml")
    runs = [run_scenario(p, out_dir=tmp_path / p.stem, fmu_dir=fmus, stop_time=0.3, figures=False,
                         compare_reference=False) for p in (SCEN / "rest_to_rest.toml", explicit)]
    assert (runs[0].out_dir / "result.csv").read_bytes() == (runs[1].out_dir / "result.csv").read_bytes()
    # an FMU whose model description lists none: every input must be given
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    with zipfile.ZipFile(fmus / "Spacecraft.fmu") as src, zipfile.ZipFile(foreign / "Spacecraft.fmu", "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                data = re.sub(rb"\s*<VendorAnnotations>.*?</VendorAnnotations>", b"", data, flags=re.S)
            dst.writestr(item, data)
    assert recorded_optional_inputs(foreign / "Spacecraft.fmu") == set()
    scen = load_scenario(SCEN / "rest_to_rest.toml")
    scen.fmus["spacecraft"] = str(foreign / "Spacecraft.fmu")
    with pytest.raises(ScenarioError, match=r"input spacecraft.torque_ext\[1\] is neither connected nor given"):
        Wiring(scen, fmus)


@pytest.mark.parametrize("interpolation", ["previous", "linear"])
def test_an_input_signal_at_many_times_is_its_value_at_each(interpolation):
    """InputSignal.at_times (what the compiled open-loop reference reads) gives at()'s numbers, at the
    table's own times, between them, before and after them, and for a constant."""
    from orchestrator.scenario import InputSignal
    rng = np.random.default_rng(3)
    table = InputSignal(np.array([0.0, 0.83, 0.83, 2.0, 3.5]), rng.normal(size=5), interpolation)
    times = np.concatenate([table.time, rng.uniform(-1.0, 5.0, 200), [0.83 - 1e-13, 0.83 + 1e-13]])
    for signal in (table, InputSignal(np.array([0.0]), np.array([0.25]), interpolation)):
        many = signal.at_times(times)
        assert many.tobytes() == np.array([signal.at(t) for t in times.tolist()]).tobytes()
