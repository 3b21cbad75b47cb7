"""Sweep overhead per run on a Dask cluster against the local process pool.

The same short sweep (runs of the open-loop simulation I, scenarios/sim1_constant_torque.toml, for
1 s at 5 ms, unit torque in random directions) with one local worker process and with one Dask worker
(a LocalCluster of one process and one thread, started before the timing: a cluster is there before
a sweep uses it).  On the Dask path the scenario and the FMUs go to the worker by content, once, and
every run's row comes back as data (orchestrator/content.py): the same as on a cluster that shares no
disk.  Reported: the time to the first row (for the pool that includes starting its worker process
and the first run's imports in it; for Dask, sending the files and the first run), then per run
in the steady state after it, the time between rows, the part of it inside the run (runs.csv's
wall_time_s) and the rest, the cost of getting a run to a worker and its row back: the difference of
that rest is the Dask path's overhead per run against the pool's.  The two are timed in turn, in
several rounds, so that a busy moment of a shared machine falls on one round.

    .venv/bin/python bench/sweep_cluster.py [--runs 24] [--repeat 3]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sweep_scaling import SWEEP  # noqa: E402  (the same sweep as the scaling benchmark, fewer runs)


def main(argv=None) -> int:
    from dask.distributed import LocalCluster

    from orchestrator.build import ensure_fmus
    from orchestrator.runs_csv import read_rows
    from orchestrator.sweep import run_sweep

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=24)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--fmus", default=str(ROOT / "build" / "fmus"))
    args = ap.parse_args(argv)
    ensure_fmus(Path(args.fmus))
    print(f"{args.runs} runs of sim1 (1 s at 5 ms, random unit torque), one worker, {args.repeat} round(s)")
    kinds = ("pool", "dask")
    first, between, inside = ({k: [] for k in kinds} for _ in range(3))
    rows = {}
    with tempfile.TemporaryDirectory() as tmp, \
            LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                         silence_logs=40) as cluster:
        sweep = Path(tmp) / "cluster.toml"
        sweep.write_text(SWEEP.format(scenario=ROOT / "scenarios" / "sim1_constant_torque.toml", runs=args.runs))
        for k in range(args.repeat):
            for how in kinds:
                out = Path(tmp) / f"r{k}{how}"
                stamps = []
                kw = {"workers": 1} if how == "pool" else {"scheduler": cluster.scheduler_address}
                res = run_sweep(sweep, out, fmu_dir=args.fmus, progress=lambda *a: stamps.append(time.perf_counter()),
                                **kw)
                _, got = read_rows(out / "runs.csv")            # in the order they came (one worker)
                rows.setdefault(how, {r["run_id"]: {c: v for c, v in r.items() if c != "wall_time_s"} for r in got})
                first[how].append(stamps[1] - stamps[0])
                between[how].append((stamps[-1] - stamps[1]) / (len(got) - 1))
                inside[how].append(sum(float(r["wall_time_s"]) for r in got[1:]) / (len(got) - 1))
                print(f"  round {k + 1}, {how}: {stamps[-1] - stamps[0]:6.2f} s, {res.failed} failed; first row after "
                      f"{first[how][-1]:.2f} s, then {between[how][-1]:.3f} s per run, {inside[how][-1]:.3f} s "
                      f"of it inside the run")
    same = "identical rows" if rows["pool"] == rows["dask"] else "ROWS DIFFER"
    med = statistics.median
    outside = {how: [b - i for b, i in zip(between[how], inside[how])] for how in kinds}
    for how in kinds:
        print(f"  {how}, medians: first row after {med(first[how]):.2f} s, then {med(between[how]):.3f} s per run, "
              f"{med(inside[how]):.3f} s inside the run, {med(outside[how]) * 1000:.1f} ms outside it")
    added = [d - p for d, p in zip(outside["dask"], outside["pool"])]
    print(f"  outside the run, the Dask path costs {med(added) * 1000:+.1f} ms per run against the pool "
          f"(median of {', '.join(f'{a * 1000:+.1f}' for a in added)}) ({same})")
    return 0 if same == "identical rows" else 1


if __name__ == "__main__":
    sys.exit(main())
