"""What the FMI boundary costs: the rest-to-rest maneuver at a 10 ms step, three ways, in one run.

(a) the physics core stepped in-process with the same fixed step, the same coupling (Jacobi) and
    the same kernels and integrators as the FMUs (exact gimbal integration, RK4 <= 5 ms in momentum
    form, the plain-float steering law and kinematics), in Python;
(a') the three slaves in-process, stepped through their own get_real/set_real/do_step with the
    compiled kernels the FMUs ship (no FMI, no pythonfmu wrapper), Jacobi;
(b) the three FMUs through the orchestrator's master (Jacobi; Gauss-Seidel, the default, shown too),
    and the whole `cmgsim run` (set-up, result.csv at every step, summary);
(c) the same FMUs in Ecos in-process (ecospy), from the exported SSP;
(f) the floor: three null pythonfmu slaves with exactly our FMUs' interfaces (each one's own
    modelDescription.xml, so the same variables, value references and output dependencies), no
    physics, stepped by the same master.  Their outputs change at every step, and a feedthrough
    output whenever an input it depends on is set, as a model's would, so that the master (which
    sends only values that changed) makes the calls it makes for ours: counted here for both.
    That is what a user of pythonfmu cannot avoid, the limit (b) is measured against.

Per-step figures time the stepping loop alone: (a) its loop, (b) and (f) CoSimulation.step, (c)
Ecos's step call, each after the set-up and initialization; (b), (b') and the two whole runs take turns,
so that their ratios (issue 28's goals) are side by side.  (a) and (b) compute the same numbers (checked
here), so b/a is the price of FMI plus pythonfmu.  The calibration line times a fixed pure-Python
loop, so that runs on a loaded machine can be compared.  Each way is timed `REPEATS` times; the
median is reported.  Run: .venv/bin/python bench/cosim_overhead.py [--quick]
"""
from __future__ import annotations

import collections
import math
import statistics
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from cmgphysics import linalg, pyramid, spacecraft as sc  # noqa: E402
from cmgphysics.steering import SteeringParams, steer  # noqa: E402
from orchestrator.build import ensure_fmus  # noqa: E402
from orchestrator.results import column  # noqa: E402
from orchestrator.run import run_scenario  # noqa: E402

SCENARIO = ROOT / "scenarios" / "rest_to_rest.toml"
STEP, STOP, REPEATS = 0.01, 60.0, 5
if "--quick" in sys.argv:
    STOP, REPEATS = 5.0, 1
MAX_SUBSTEP = 0.005          # the Spacecraft FMU's internal RK4 step bound
NAMES = [f"cmg.gimbal_angle[{i}]" for i in range(1, 5)] + [f"spacecraft.q[{i}]" for i in range(1, 5)]


def in_process(step=STEP, stop=STOP):
    """(a): the rest-to-rest scenario's parameters, Jacobi coupling as the FMUs see it.

    Returns (seconds in the stepping loop, the gimbal angles and attitude at every step).
    """
    array = pyramid(1.15)
    params = SteeringParams(C=1.0, p=1.0, rate_norm_max=4.0)
    I = np.diag([15.0, 12.0, 10.0])
    I_inv = np.linalg.inv(I)
    I_inv_rows = I_inv.tolist()
    k_gain, K = 2.0, np.array([8.0, 7.0, 6.0])
    q_target = np.array([1.0, 0.0, 0.0, 0.0])
    q = sc.normalize_quaternion([0.7071, 0.7071, 0.0, 0.0])
    sigma = [0.0] * 4
    h, J = array.momentum_jacobian(sigma)
    H = np.array(h)           # I omega0 + h with omega0 = 0
    substeps = max(1, math.ceil(step / MAX_SUBSTEP - 1e-9))

    def spacecraft_out(q, H, h_in):
        w = linalg.matvec(I_inv_rows, [a - b for a, b in zip(H.tolist(), h_in)])
        return sc.control_torque(sc.error_quaternion(q, q_target), w, k_gain, K)

    def clip(rate):
        return [min(max(r, -4.0), 4.0) for r in rate]

    # consistent outputs at t = 0
    t = 0.0
    tau_cmd = spacecraft_out(q, H, h)
    rate_cmd = steer(4, array, sigma, tau_cmd, t, params, J).rate.tolist()
    torque = linalg.matvec(J, clip(rate_cmd))
    n = int(round(stop / step))
    out = [sigma + q.tolist()]
    t0 = time.perf_counter()
    for k in range(1, n + 1):
        # every FMU steps with the inputs of the last exchange ...
        h_in, torque_in, tau_in, sigma_in, J_in, rate_in = h, torque, tau_cmd, sigma, J, clip(rate_cmd)
        q, H = sc.propagate_momentum(I_inv, q, H, h_in, torque_in, step, substeps)
        sigma = [s + r * step for s, r in zip(sigma_in, rate_in)]
        t = k * step
        # ... then all outputs are read once (a feedthrough output still sees the old inputs)
        h, J = array.momentum_jacobian(sigma)
        torque = linalg.matvec(J, rate_in)
        tau_cmd = spacecraft_out(q, H, h_in)
        rate_cmd = steer(4, array, sigma_in, tau_in, t, params, J_in).rate.tolist()
        out.append(sigma + q.tolist())
    return time.perf_counter() - t0, np.array(out)


def in_process_compiled(kernels_library, step=STEP, stop=STOP):
    """(a'): the three slaves in-process, through their own get_real/set_real/do_step (no FMI, no
    pythonfmu wrapper), with the compiled kernels the FMUs ship; Jacobi coupling, the scenario's
    parameters.  Returns (seconds in the stepping loop, the gimbal angles and attitude at every step)."""
    import os

    from fmus.cmg_array.cmg_array_fmu import CmgArray
    from fmus.spacecraft.spacecraft_fmu import Spacecraft
    from fmus.steering.steering_fmu import SteeringLaw
    from orchestrator.scenario import load_scenario
    from orchestrator.wiring import Wiring
    scen = load_scenario(SCENARIO)
    os.environ["CMGSIM_KERNELS"] = str(kernels_library)
    try:
        slaves = {"cmg": CmgArray(instance_name="cmg"), "steering": SteeringLaw(instance_name="steering"),
                  "spacecraft": Spacecraft(instance_name="spacecraft")}
        vr = {(i, v.name): k for i, s in slaves.items() for k, v in s.vars.items()}
        # the parameters as the master applies them, element by element: the scenario's [parameters] and
        # what its [array] gives both the CmgArray and the SteeringLaw
        for (inst, name), value in Wiring(scen, ROOT / "build" / "fmus").params.items():
            s = slaves[inst]
            setter = s.set_integer if s._vars_by_name[name.split("[")[0]].kind == "Integer" else s.set_real
            setter([vr[(inst, name)]], [value])
        for s in slaves.values():
            s.setup_experiment(0.0)
            s.enter_initialization_mode()     # the FMI state machine: exit below only from initialization mode
        links = []          # (destination, its input vrs, source, its output vrs), in the scenario's order
        for source, destination, _ in scen.connections:
            (si, so), (di, dn) = source.split(".", 1), destination.split(".", 1)
            outs = [e for e, _ in slaves[si]._vars_by_name[so].elements()]
            ins = [e for e, _ in slaves[di]._vars_by_name[dn].elements()]
            links.append((slaves[di], [vr[(di, n)] for n in ins], slaves[si], [vr[(si, n)] for n in outs]))
        angles, q = slaves["cmg"].v["gimbal_angle"], slaves["spacecraft"].v["q"]     # NAMES, read in place
        for _ in links:          # consistent inputs at the start, in initialization mode, as the master sets them
            for dst, ins, src, outs in links:
                dst.set_real(ins, src.get_real(outs))
        for s in slaves.values():
            s.exit_initialization_mode()
        assert all(s._kernel_step is not None for s in slaves.values()), "the compiled kernels did not load"
        latest = [src.get_real(outs) for _, _, src, outs in links]
        n = int(round(stop / step))
        rows = [angles.tolist() + q.tolist()]
        t0 = time.perf_counter()
        for k in range(n):
            t = k * step
            for (dst, ins, _, _), values in zip(links, latest):
                dst.set_real(ins, values)
            for s in slaves.values():
                s.do_step(t, step)
            latest = [src.get_real(outs) for _, _, src, outs in links]
            rows.append(angles.tolist() + q.tolist())
        return time.perf_counter() - t0, np.array(rows)
    finally:
        del os.environ["CMGSIM_KERNELS"]


def shipped_kernels(fmu: Path, out: Path) -> Path:
    """The compiled kernels the FMU carries, written to out."""
    from fmus.kernels import LIBRARY_NAME
    with zipfile.ZipFile(fmu) as z:
        out.write_bytes(z.read(next(n for n in z.namelist() if n.endswith("/" + LIBRARY_NAME))))
    return out


def master_loop(master, fmu_dir):
    """(b), the master alone: CoSimulation.step over the scenario, nothing recorded but the angles."""
    from orchestrator.master import CoSimulation
    from orchestrator.scenario import load_scenario
    scen = load_scenario(SCENARIO)
    scen.master = master
    sim = CoSimulation(scen, fmu_dir)
    sim.setup()
    idx = [sim.index[tuple(n.split(".", 1))] for n in NAMES]
    n = int(round(STOP / STEP))
    out = [[sim.latest[i] for i in idx]]
    t0 = time.perf_counter()
    for _ in range(n):
        sim.step(STEP)
        out.append([sim.latest[i] for i in idx])
    wall = time.perf_counter() - t0
    sim.close()
    return wall, np.array(out)


def through_run(master, fmu_dir, out):
    """(b), all of `cmgsim run`: set-up, result.csv, summary (no figures)."""
    t0 = time.perf_counter()
    res = run_scenario(SCENARIO, [], out, step=STEP, master=master, fmu_dir=fmu_dir, figures=False,
                       compare_reference=False, stop_time=STOP)
    return time.perf_counter() - t0, np.column_stack([column(res.columns, res.data, n) for n in NAMES])


def in_ecos(ssp):
    """(c): Ecos's step call over the scenario; returns (seconds, q[1] at the end)."""
    from orchestrator.hostenv import import_ecospy
    ecospy = import_ecospy()
    EcosLib, EcosSimulation = ecospy.EcosLib, ecospy.EcosSimulation
    EcosLib.set_log_level("warn")
    sim = EcosSimulation(step_size=STEP, ssp_path=str(ssp))
    sim.init(parameter_set="scenario")
    t0 = time.perf_counter()
    sim.step(int(round(STOP / STEP)))
    wall = time.perf_counter() - t0
    q1 = sim.get_real("spacecraft::q[1]")
    sim.terminate()
    return wall, q1


NULL_SLAVE = '''\
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real

VARIABLES = {variables!r}
FEEDS = {feeds!r}   # input value reference -> the outputs that depend on it directly


class {model}(Fmi2Slave):
    """The interface of {model} (same names, causalities and value references), no physics."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.values, self.changes = [], 0.0
        for name, kind, causality, variability, start in VARIABLES:
            vr = len(self.values)
            self.values.append(start)
            var = {{"Real": Real, "Integer": Integer, "Boolean": Boolean}}[kind](
                name, causality=Fmi2Causality[causality], variability=Fmi2Variability[variability],
                getter=lambda vr=vr: self.values[vr], setter=lambda x, vr=vr: self.values.__setitem__(vr, x))
            self.register_variable(var, nested=False)
        self.outputs = [vr for vr, (_, kind, causality, _, _) in enumerate(VARIABLES)
                        if causality == "output" and kind == "Real"]

    def get_real(self, vrs):
        values = self.values
        return [values[vr] for vr in vrs]

    get_integer = get_boolean = get_real

    def set_real(self, vrs, values):
        mine = self.values
        for vr, x in zip(vrs, values):
            mine[vr] = x
        self.changes += 1.0
        c = self.changes
        for vr in vrs:
            for out in FEEDS.get(vr, ()):
                mine[out] = c

    set_integer = set_boolean = set_real

    def do_step(self, current_time, step_size):
        """Every output takes a new value at every step, and the direct-feedthrough ones when an input
        they depend on is set, as a model's would: so the master, which sends only values that changed,
        makes the calls it makes for ours."""
        self.changes += 1.0
        values, c = self.values, self.changes
        for vr in self.outputs:
            values[vr] = c
        return True
'''


def _start(v):
    if v.type == "Boolean":
        return v.start in ("true", "1", True)
    if v.type == "Integer":
        return int(v.start)
    return float(v.start) if v.start is not None else 0.0


def build_null_fmus(fmu_dir: Path, out: Path) -> Path:
    """Null FMUs in out, one per .fmu in fmu_dir: pythonfmu's own binary and a slave without physics
    that registers the same variables in value-reference order, under that FMU's modelDescription.xml
    (so the same variables, value references and output dependencies: the master makes the same
    exchanges)."""
    from fmpy import read_model_description
    from pythonfmu.builder import FmuBuilder
    out.mkdir(parents=True, exist_ok=True)
    for fmu in sorted(Path(fmu_dir).glob("*.fmu")):
        md = read_model_description(str(fmu))
        model = md.coSimulation.modelIdentifier
        vs = sorted(md.modelVariables, key=lambda v: v.valueReference)
        assert [v.valueReference for v in vs] == list(range(len(vs))), f"{fmu}: value references are not 0..n-1"
        variables = [(v.name, v.type, v.causality, v.variability, _start(v)) for v in vs]
        feeds = {}
        for o in md.outputs:
            for v in o.dependencies or ():
                feeds.setdefault(v.valueReference, []).append(o.variable.valueReference)
        script = out / "src" / model / f"{model}.py"
        script.parent.mkdir(parents=True, exist_ok=True)
        script.write_text(NULL_SLAVE.format(model=model, variables=variables, feeds=feeds))
        aside = FmuBuilder.build_FMU(script, dest=out / "src" / model)
        with zipfile.ZipFile(fmu) as real, zipfile.ZipFile(aside) as null, \
                zipfile.ZipFile(out / f"{model}.fmu", "w", zipfile.ZIP_DEFLATED) as both:
            for item in null.infolist():     # pythonfmu's binary and the null slave, our model description
                both.writestr(item, real.read(item.filename) if item.filename == "modelDescription.xml"
                              else null.read(item))
    return out


def fmi_calls(master, fmu_dir, steps=200):
    """{call: count} the master makes over the first steps of the scenario (each FMU's fmi2Set*,
    fmi2Get* and fmi2DoStep functions wrapped with a counter after set-up)."""
    from orchestrator.master import CoSimulation
    from orchestrator.scenario import load_scenario
    scen = load_scenario(SCENARIO)
    scen.master = master
    sim = CoSimulation(scen, fmu_dir)
    sim.setup()
    calls = collections.Counter()
    for inst in sim.instances.values():
        for fn in [f"fmi2{op}{typ}" for op in ("Set", "Get") for typ in ("Real", "Integer", "Boolean")] + ["fmi2DoStep"]:
            real = getattr(inst.fmu.dll, fn)

            def counted(*args, real=real, key=(inst.name, fn)):
                calls[key] += 1
                return real(*args)
            counted.__name__ = real.__name__
            setattr(inst.fmu.dll, fn, counted)
    sim._ops.clear()          # the compiled calls were made at set-up, with the functions unwrapped
    sim._plans.clear()
    for _ in range(steps):
        sim.step(STEP)
    sim.close()
    return calls


def timed(fn, *args):
    """Median of REPEATS runs of fn, which returns (seconds, result)."""
    runs = [fn(*args) for _ in range(REPEATS)]
    return statistics.median(w for w, _ in runs), runs[-1][1]


def interleaved(*ways):
    """[(median seconds, result of the last run)] of REPEATS runs of each way, (fn, *args) returning
    (seconds, result), the ways taking turns."""
    runs = [[] for _ in ways]
    for _ in range(REPEATS):
        for done, (fn, *args) in zip(runs, ways):
            done.append(fn(*args))
    return [(statistics.median(w for w, _ in done), done[-1][1]) for done in runs]


def calibration() -> float:
    """ms for a fixed pure-Python loop (min of 5): how fast this machine runs Python right now."""
    def spin():
        t0, acc = time.perf_counter(), 0
        for i in range(200_000):
            acc += i * i
        return time.perf_counter() - t0
    return 1e3 * min(spin() for _ in range(5))


def main():
    from orchestrator.wiring import Wiring
    from orchestrator.scenario import load_scenario
    from orchestrator.ssp import export_ssp
    fmu_dir = ensure_fmus(ROOT / "build" / "fmus")
    steps = int(round(STOP / STEP))
    cal0 = calibration()
    with tempfile.TemporaryDirectory() as tmp:
        null_dir = build_null_fmus(fmu_dir, Path(tmp) / "null")
        ssp = export_ssp(Wiring(load_scenario(SCENARIO), fmu_dir), Path(tmp) / "r2r.ssp")
        ta, xa = timed(in_process)
        tac, xac = timed(in_process_compiled, shipped_kernels(fmu_dir / "CmgArray.fmu", Path(tmp) / "kernels.so"))
        # (b), (b') and the two whole runs take turns, so that the machine's drift falls on all four
        (tb, xb), (tg, _), (tr, xr), (trg, _) = interleaved(
            (master_loop, "jacobi", fmu_dir), (master_loop, "gauss-seidel", fmu_dir),
            (through_run, "jacobi", fmu_dir, Path(tmp) / "b"), (through_run, "gauss-seidel", fmu_dir, Path(tmp) / "bg"))
        tf, _ = timed(master_loop, "jacobi", null_dir)
        tfg, _ = timed(master_loop, "gauss-seidel", null_dir)
        tc, q1c = timed(in_ecos, ssp)
        calls = {(m, d): sum(fmi_calls(m, d).values()) for m in ("jacobi", "gauss-seidel") for d in (fmu_dir, null_dir)}
    cal1 = calibration()
    agree = float(np.max(np.abs(xa - xb)))
    per = lambda t: 1e6 * t / steps  # noqa: E731
    print(f"rest-to-rest, {STOP:g} s at {STEP * 1e3:g} ms = {steps} communication steps; median of {REPEATS}")
    print(f"calibration loop: {cal0:.1f} ms before, {cal1:.1f} ms after")
    print(f"(a) physics core in-process, Jacobi   : {per(ta):8.1f} us/step   real-time factor {STOP / ta:6.1f}")
    print(f"(a') the slaves in-process, compiled   : {per(tac):8.1f} us/step   real-time factor {STOP / tac:6.1f}")
    print(f"(b) FMUs, orchestrator master, Jacobi  : {per(tb):8.1f} us/step   real-time factor {STOP / tb:6.1f}")
    print(f"    FMUs, orchestrator master, G-Seidel: {per(tg):8.1f} us/step   real-time factor {STOP / tg:6.1f}")
    print(f"    all of `cmgsim run`, Jacobi        : {per(tr):8.1f} us/step   real-time factor {STOP / tr:6.1f}")
    print(f"    all of `cmgsim run`, G-Seidel      : {per(trg):8.1f} us/step   real-time factor {STOP / trg:6.1f}")
    print(f"(c) FMUs in Ecos in-process, Jacobi    : {per(tc):8.1f} us/step")
    print(f"(f) null pythonfmu slaves, Jacobi      : {per(tf):8.1f} us/step   real-time factor {STOP / tf:6.1f}")
    print(f"    null pythonfmu slaves, G-Seidel    : {per(tfg):8.1f} us/step   real-time factor {STOP / tfg:6.1f}")
    print(f"FMI calls over 200 steps, ours / null: Jacobi {calls['jacobi', fmu_dir]} / {calls['jacobi', null_dir]}, "
          f"Gauss-Seidel {calls['gauss-seidel', fmu_dir]} / {calls['gauss-seidel', null_dir]}")
    print(f"goals: b/f = {tb / tf:.2f} (<= 1.5)   b'/f' Gauss-Seidel = {tg / tfg:.2f} (<= 2)   "
          f"`cmgsim run` real-time factor {STOP / tr:.0f} Jacobi, {STOP / trg:.0f} Gauss-Seidel   "
          f"(a) real-time factor {STOP / ta:.0f}, (a') {STOP / tac:.0f}   b/c = {tb / tc:.2f} (<= 1)")
    print(f"goals (issue 28): all of `cmgsim run` / its stepping: Jacobi {tr / tb:.2f} (<= 1.5), "
          f"Gauss-Seidel {trg / tg:.2f} (<= 1.5)")
    print(f"(a) and (b) agree to {agree:.1e} in gimbal angles and attitude (the recorded run to "
          f"{float(np.max(np.abs(xr - xb))):.1e}); Ecos q[1] at {STOP:g} s differs from (b) by "
          f"{abs(q1c - xb[-1, 4]):.1e}")
    agree_c = float(np.max(np.abs(xac - xb)))
    print(f"(a') and (b) agree to {agree_c:.1e}")
    assert agree < 1e-9 and agree_c == 0.0, "an in-process loop no longer computes what the FMUs compute"


if __name__ == "__main__":
    main()
