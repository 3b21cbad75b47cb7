"""What the monolithic reference costs: its RK4 loops compiled (the kernels the FMUs ship) against Python.

`cmgsim run` compares every run with the scenario's monolithic reference (orchestrator.reference,
cmgphysics.simulate: the steering law inside an RK4 of the whole system, 5 ms closed loop, 1 ms open
loop), and `cmgsim reference` writes it.  This times reference_run on four shipped scenarios (laws 4,
0, 0 and DSEA) with CMGSIM_KERNELS unset (the compiled loops, from the CmgArray FMU) and =python, checks
that both give the same trajectory to the bit, and prints the calibration loop of cosim_overhead.py.
Run: .venv/bin/python bench/reference.py
"""
from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.cosim_overhead import calibration  # noqa: E402
from orchestrator.build import ensure_fmus  # noqa: E402
from orchestrator.reference import given_parameters, reference_run  # noqa: E402
from orchestrator.scenario import prepare_scenario  # noqa: E402
from orchestrator.wiring import Wiring  # noqa: E402

SCENARIOS = ("rest_to_rest", "sim1_constant_torque", "sim2_switching_torque", "closed_loop_singular_slew")
REPEATS = 3


def timed_reference(name: str, fmu_dir: Path, kernels: str) -> tuple[float, object]:
    """(median seconds of REPEATS reference runs, the last trajectory) with the kernels chosen."""
    if kernels == "python":
        os.environ["CMGSIM_KERNELS"] = "python"
    else:
        os.environ.pop("CMGSIM_KERNELS", None)
    scen = prepare_scenario(ROOT / "scenarios" / f"{name}.toml", None, None, None)
    wiring = Wiring(scen, fmu_dir, [])
    wiring.applied = given_parameters(wiring)
    walls, traj = [], None
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        traj, why = reference_run(wiring)
        walls.append(time.perf_counter() - t0)
        assert traj is not None, why
    os.environ.pop("CMGSIM_KERNELS", None)
    return statistics.median(walls), traj


def main():
    fmu_dir = ensure_fmus(ROOT / "build" / "fmus")
    print(f"calibration loop: {calibration():.1f} ms")
    for name in SCENARIOS:
        tc, a = timed_reference(name, fmu_dir, "compiled")
        tp, b = timed_reference(name, fmu_dir, "python")
        same = all(np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True)
                   for f in ("t", "sigma", "sigma_dot", "torque_cmd", "torque_out", "h", "m", "det_je"))
        span = float(a.t[-1] - a.t[0])
        print(f"{name:24s}: {span:5.1f} s simulated; compiled {tc:7.3f} s (real-time factor {span / tc:6.0f}), "
              f"Python {tp:7.3f} s (real-time factor {span / tp:4.0f}); {tp / tc:5.1f} x; same to the bit: {same}")
        assert same, "the compiled reference no longer computes what the Python one computes"


if __name__ == "__main__":
    main()
