"""Sweep scaling: the same 200 runs with 1 and with 2 worker processes, and the speed-up.

Each run is the open-loop simulation I (scenarios/sim1_constant_torque.toml, scaled null motion law)
for 1 s at 5 ms with the unit torque request in a random direction.  The wall times include
starting the worker pool.  Goal: a speed-up of at least 1.8 on 2 cores.

    .venv/bin/python bench/sweep_scaling.py [--runs 200] [--workers 1,2] [--check]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

GOAL = 1.8

SWEEP = """
description = "sweep scaling benchmark: sim1 for 1 s, unit torque in random directions"
scenario = "{scenario}"
runs = {runs}
seed = 1

[experiment]
stop_time = 1.0
step = 0.005

[vary]
"steering.torque_cmd" = {{distribution = "unit_sphere"}}
"""


def _spin(n: int) -> float:
    t = time.perf_counter()
    s = 0
    for i in range(n):
        s += i * i
    return time.perf_counter() - t


def machine_scaling(n: int = 10_000_000) -> float:
    """Throughput of two pure-Python loops in two processes over one loop alone: what the cores give."""
    import multiprocessing
    one = _spin(n)
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        t0 = time.perf_counter()
        pool.map(_spin, [n, n])
        two = time.perf_counter() - t0
    return 2 * one / two


def main(argv=None) -> int:
    from orchestrator.run import ensure_fmus
    from orchestrator.sweep import read_rows, run_sweep

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts; the first is the baseline")
    ap.add_argument("--fmus", default=str(ROOT / "build" / "fmus"))
    ap.add_argument("--check", action="store_true", help=f"exit 1 if the speed-up of 2 workers is below {GOAL}")
    args = ap.parse_args(argv)
    counts = [int(x) for x in args.workers.split(",")]
    ensure_fmus(Path(args.fmus))
    print(f"{args.runs} runs of sim1 (1 s at 5 ms, random unit torque), {os.cpu_count()} cores")
    times, rows = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        sweep = Path(tmp) / "scaling.toml"
        sweep.write_text(SWEEP.format(scenario=ROOT / "scenarios" / "sim1_constant_torque.toml", runs=args.runs))
        for n in counts:
            out = Path(tmp) / f"w{n}"
            t0 = time.perf_counter()
            res = run_sweep(sweep, out, workers=n, fmu_dir=args.fmus, progress=False)
            times[n] = time.perf_counter() - t0
            _, got = read_rows(out / "runs.csv")
            rows[n] = {r["run_id"]: {k: v for k, v in r.items() if k != "wall_time_s"} for r in got}
            per_run = sum(float(r["wall_time_s"]) for r in got) / len(got)
            print(f"  {n} worker(s): {times[n]:7.2f} s wall, {res.failed} failed, "
                  f"{per_run:.3f} s per run inside a worker")
    base = counts[0]
    for n in counts[1:]:
        same = "identical rows" if rows[n] == rows[base] else "ROWS DIFFER"
        print(f"  speed-up {base} -> {n} workers: {times[base] / times[n]:.2f} ({same})")
    print(f"  for comparison, two pure-Python loops in two processes: {machine_scaling():.2f} x one alone")
    if args.check and 2 in times and base == 1:
        return 0 if times[1] / times[2] >= GOAL else 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
