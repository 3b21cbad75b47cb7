"""What the FMI boundary costs: the rest-to-rest maneuver at a 10 ms step, three ways, in one run.

(a) the physics core stepped in-process with the same fixed step, the same coupling (Jacobi) and
    the same integrators as the FMUs (exact gimbal integration, RK4 <= 5 ms in momentum form);
(b) the three FMUs through the orchestrator (`cmgsim run --master jacobi`; Gauss-Seidel shown too);
(c) the same FMUs in Ecos in-process (ecospy), from the exported SSP.

(a) and (b) compute the same numbers (checked here), so b/a is the price of FMI plus pythonfmu.
Each way is timed `REPEATS` times; the median is reported.  Run: .venv/bin/python bench/cosim_overhead.py
"""
from __future__ import annotations

import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from cmgphysics import pyramid, spacecraft as sc  # noqa: E402
from cmgphysics.steering import SteeringParams, steer  # noqa: E402
from orchestrator.run import column, ensure_fmus, run_scenario  # noqa: E402

SCENARIO = ROOT / "scenarios" / "rest_to_rest.toml"
STEP, STOP, REPEATS = 0.01, 60.0, 3
if "--quick" in sys.argv:
    STOP, REPEATS = 5.0, 1
MAX_SUBSTEP = 0.005          # the Spacecraft FMU's internal RK4 step bound


def in_process(step=STEP, stop=STOP):
    """(a): the rest-to-rest scenario's parameters, Jacobi coupling as the FMUs see it."""
    array = pyramid(1.15)
    params = SteeringParams(C=1.0, p=1.0, rate_norm_max=4.0)
    I = np.diag([15.0, 12.0, 10.0])
    I_inv = np.linalg.inv(I)
    k_gain, K = 2.0, np.array([8.0, 7.0, 6.0])
    q_target = np.array([1.0, 0.0, 0.0, 0.0])
    q = sc.normalize_quaternion([0.7071, 0.7071, 0.0, 0.0])
    sigma = np.zeros(4)
    h = array.momentum(sigma)
    H = I @ np.zeros(3) + h
    substeps = max(1, math.ceil(step / MAX_SUBSTEP - 1e-9))

    def spacecraft_out(q, H, h_in):
        w = I_inv @ (H - h_in)
        return sc.control_torque(sc.error_quaternion(q, q_target), w, k_gain, K)

    # consistent outputs at t = 0
    t = 0.0
    tau_cmd = spacecraft_out(q, H, h)
    rate_cmd = steer(4, array, sigma, tau_cmd, t, params).rate
    torque = array.jacobian(sigma) @ np.clip(rate_cmd, -4.0, 4.0)
    n = int(round(stop / step))
    out = np.empty((n + 1, 8))
    out[0] = np.concatenate((sigma, q))
    for k in range(1, n + 1):
        # every FMU steps with the inputs of the last exchange ...
        h_in, torque_in, tau_in, sigma_in, rate_in = h, torque, tau_cmd, sigma, np.clip(rate_cmd, -4.0, 4.0)
        q, H = sc.propagate_momentum(I_inv, q, H, h_in, torque_in, step, substeps)
        sigma = sigma_in + rate_in * step
        t = k * step
        # ... then all outputs are read once (a feedthrough output still sees the old inputs)
        h, torque = array.momentum(sigma), array.jacobian(sigma) @ rate_in
        tau_cmd = spacecraft_out(q, H, h_in)
        rate_cmd = steer(4, array, sigma_in, tau_in, t, params).rate
        out[k] = np.concatenate((sigma, q))
    return out


def through_fmus(master, fmu_dir, out):
    res = run_scenario(SCENARIO, [], out, step=STEP, master=master, fmu_dir=fmu_dir, figures=False,
                       compare_reference=False, stop_time=STOP)
    names = [f"cmg.gimbal_angle[{i}]" for i in range(1, 5)] + [f"spacecraft.q[{i}]" for i in range(1, 5)]
    return np.column_stack([column(res.columns, res.data, n) for n in names])


def in_ecos(ssp):
    from ecospy import EcosLib, EcosSimulation
    EcosLib.set_log_level("warn")
    sim = EcosSimulation(step_size=STEP, ssp_path=str(ssp))
    sim.init(parameter_set="scenario")
    sim.step(int(round(STOP / STEP)))
    q1 = sim.get_real("spacecraft::q[1]")
    sim.terminate()
    return q1


def timed(fn, *args):
    times, result = [], None
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        result = fn(*args)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), result


def main():
    from orchestrator.master import CoSimulation
    from orchestrator.scenario import load_scenario
    from orchestrator.ssp import export_ssp
    fmu_dir = ensure_fmus(ROOT / "build" / "fmus")
    steps = int(round(STOP / STEP))
    with tempfile.TemporaryDirectory() as tmp:
        ssp = export_ssp(CoSimulation(load_scenario(SCENARIO), fmu_dir), Path(tmp) / "r2r.ssp")
        ta, xa = timed(in_process)
        tb, xb = timed(through_fmus, "jacobi", fmu_dir, Path(tmp) / "b")
        tg, _ = timed(through_fmus, "gauss-seidel", fmu_dir, Path(tmp) / "g")
        tc, q1c = timed(in_ecos, ssp)
    agree = float(np.max(np.abs(xa - xb)))
    per = lambda t: 1e6 * t / steps  # noqa: E731
    print(f"rest-to-rest, {STOP:g} s at {STEP * 1e3:g} ms = {steps} communication steps; median of {REPEATS}")
    print(f"(a) physics core in-process, Jacobi : {per(ta):8.1f} us/step")
    print(f"(b) FMUs via orchestrator, Jacobi    : {per(tb):8.1f} us/step   real-time factor {STOP / tb:6.1f}")
    print(f"    FMUs via orchestrator, G-Seidel  : {per(tg):8.1f} us/step   real-time factor {STOP / tg:6.1f}")
    print(f"(c) FMUs in Ecos in-process, Jacobi  : {per(tc):8.1f} us/step")
    print(f"b/a = {tb / ta:.2f}  (goal <= 1.3)   b/c = {tb / tc:.2f}  (goal <= 1)   "
          f"real-time factor of (b) {STOP / tb:.0f} (goal >= 200)")
    print(f"(a) and (b) agree to {agree:.1e} in gimbal angles and attitude; Ecos q[1] at {STOP:g} s differs from "
          f"(b) by {abs(q1c - xb[-1, 4]):.1e}")
    assert agree < 1e-9, "the in-process loop no longer computes what the FMUs compute"


if __name__ == "__main__":
    main()
