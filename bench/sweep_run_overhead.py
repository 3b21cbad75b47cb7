"""What a sweep's run costs beyond its steps: the shipped random-directions sweep, run by run (issue 28).

For each of the first runs of sweeps/laws_random_directions.toml (every law of its grid, draw by draw),
side by side in one process: the whole run as a sweep's worker makes it (orchestrator.outcome.run_one:
the FMUs instantiated and set up, the steps, result.csv's first and last rows, the summary and the
scores of the row), and its steps alone through the same FMUs (CoSimulation.step over the run's
communication points, after a set-up that is not timed).  The ratio of the two is what the run costs
per unit of stepping; the goal is at most 1.3.  The calibration line times the fixed pure-Python loop
of bench/cosim_overhead.py.  Run: .venv/bin/python bench/sweep_run_overhead.py [--runs N] [--rounds R]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.cosim_overhead import calibration  # noqa: E402

SWEEP = ROOT / "sweeps" / "laws_random_directions.toml"


def steps_alone(spec: dict, files: dict) -> float:
    """Seconds in CoSimulation.step over the run's communication points (its set-up not timed)."""
    from orchestrator.master import CoSimulation, communication_points
    from orchestrator.scenario import prepare_scenario
    scen = prepare_scenario(files[spec["scenario"]], spec["step"], spec["master"], spec["stop_time"],
                            spec["inputs"], None, None, {i: str(files[h]) for i, h in spec["fmus"].items()})
    sim = CoSimulation(scen, Path(files[spec["scenario"]]).parent, list(spec["overrides"]))
    sim.setup()
    points = communication_points(scen.start_time, scen.stop_time, scen.step).tolist()
    try:
        t0 = time.perf_counter()
        for k in range(1, len(points)):
            sim.step(points[k] - points[k - 1])
            sim.t = points[k]
        return time.perf_counter() - t0
    finally:
        sim.close()


def main():
    from orchestrator.build import ensure_fmus
    from orchestrator.content import sweep_content
    from orchestrator.outcome import run_one
    from orchestrator.run_list import load_sweep, run_specs
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=60, help="the first N runs of the sweep (default 60: ten draws)")
    ap.add_argument("--rounds", type=int, default=1, help="times over those runs (default 1)")
    args = ap.parse_args()
    fmu_dir = ensure_fmus(ROOT / "build" / "fmus")
    sw = load_sweep(SWEEP, fmu_dir)
    content = sweep_content(sw.scenario, fmu_dir)
    specs = run_specs(sw, content)[:args.runs]
    files = content.paths
    run_one(specs[0], files)            # the first run's imports and loading are not a run's cost
    cal0 = calibration()
    whole, steps, laws = [], [], []
    for _ in range(args.rounds):
        for spec in specs:              # the two ways alternate, so that the machine's drift falls on both
            t0 = time.perf_counter()
            row = run_one(spec, files)
            whole.append(time.perf_counter() - t0)
            assert not str(row["outcome"]).startswith("failed"), row["outcome"]
            steps.append(steps_alone(spec, files))
            laws.append(spec["law"])
    cal1 = calibration()
    ratios = [w / s for w, s in zip(whole, steps)]
    print(f"{SWEEP.name}: the first {len(specs)} runs x {args.rounds} round(s), each run and its steps alone, side by side")
    print(f"calibration loop: {cal0:.1f} ms before, {cal1:.1f} ms after")
    for law in sorted(set(laws), key=str):
        mine = [k for k, x in enumerate(laws) if x == law]
        print(f"  law {law!s:<20}: run {1e3 * statistics.median(whole[k] for k in mine):7.1f} ms, steps "
              f"{1e3 * statistics.median(steps[k] for k in mine):7.1f} ms, ratio "
              f"{statistics.median(ratios[k] for k in mine):.2f}")
    print(f"per run (medians): whole run {1e3 * statistics.median(whole):.1f} ms, its steps "
          f"{1e3 * statistics.median(steps):.1f} ms")
    print(f"goal (issue 28): a sweep's run / its steps = {statistics.median(ratios):.2f} (<= 1.3); "
          f"total {sum(whole):.2f} s / {sum(steps):.2f} s = {sum(whole) / sum(steps):.2f}")


if __name__ == "__main__":
    main()
