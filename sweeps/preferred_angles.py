"""Preferred gimbal angles (issue 13) on the benchmark's directions, in-process (no FMUs).

For the first RUNS directions of sweeps/benchmark_open_loop.toml (its seed and distribution: row r of
default_rng([seed, crc32("steering.torque_cmd")]).standard_normal((runs, 3)), normalized, as
orchestrator/sweep.py draws them) and each law, the goal (cmgphysics.scoring) from sigma = 0 and from
the start cmgphysics.planning.plan prefers on sigma = 0's null manifold; the planning cost (wall
time, candidates scored) and the repositioning time.  The run from sigma = 0 is checked against the
co-simulation benchmark's runs.csv where one is found (--benchmark DIR).

    PYTHONPATH=. .venv/bin/python sweeps/preferred_angles.py [--runs 200] [--laws 4,0,2,8,1]
                  [--benchmark out/benchmark_open_loop] [--tuned out/benchmark_dsea_tuned] [--out out/preferred_angles]
    ... sweeps/preferred_angles.py --fixed 0.55 --laws 0,4,1,8    # one start (x, -x, x, -x) for every direction,
                                                                 # paired with the benchmark's runs from sigma = 0
    ... sweeps/preferred_angles.py --check out/preferred_angles   # the moved starts through the FMUs

Writes OUT/runs.csv (one row per law and direction) and OUT/summary.md.  One process; about 10 min
for 200 directions and five laws on one core.  It is kept here with the sweep files whose directions
it reuses, not in bench/ (which `make bench` runs whole).
"""
from __future__ import annotations

import argparse
import csv
import math
import sys
import time
import tomllib
import zlib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cmgphysics.kinematics import pyramid                       # noqa: E402
from cmgphysics.planning import null_manifold, plan             # noqa: E402
from cmgphysics.steering import LAWS, SteeringParams            # noqa: E402
from orchestrator.report import fraction_text as frac           # noqa: E402

#: the benchmark's settings per law (docs/steering_benchmark.md): law 4 with simulation I's C, p;
#: law 8 with the tuned damping onset (sweeps/benchmark_dsea_tuned.toml); the rest at their defaults
PARAMS = {4: SteeringParams(C=1.25, p=1.5), 8: SteeringParams(sda_sv_min=0.05)}
KEY = "steering.torque_cmd"


def directions(sweep_file: Path, runs: int) -> np.ndarray:
    spec = tomllib.loads(sweep_file.read_text())
    assert spec["vary"][KEY] == {"distribution": "unit_sphere"}, spec["vary"][KEY]
    rng = np.random.default_rng([spec["seed"], zlib.crc32(KEY.encode("utf-8"))])
    x = rng.standard_normal(size=(spec["runs"], 3))
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    return x[:runs]


def benchmark_rows(folder: Path | None, law_filter=None) -> dict:
    """{(law, draw): row} of a benchmark's runs.csv (empty if there is none)."""
    if folder is None or not (folder / "runs.csv").exists():
        return {}
    with open(folder / "runs.csv", newline="") as fh:
        return {(int(r["law"]), int(r["draw"])): r for r in csv.DictReader(fh)
                if law_filter is None or int(r["law"]) in law_filter}


def check_cosim(folder: Path) -> int:
    """The planned starts through the FMUs: sweeps/benchmark_open_loop.toml's scenario and step, the
    law's benchmark setting, cmg.gimbal_angle0 = the preferred angles; goal_met against the plan's."""
    from orchestrator.run import run_scenario
    scenario = ROOT / "scenarios/sim1_constant_torque.toml"
    extra = {4: [("steering.C", 1.25), ("steering.p", 1.5)], 8: [("steering.sda_sv_min", 0.05)]}
    with open(folder / "runs.csv", newline="") as fh:
        moved = [r for r in csv.DictReader(fh) if float(r["arc_rad"]) > 0]
    agree = 0
    for r in moved:
        law = int(r["law"])
        sigma0 = [float(r[f"pref{i}"]) for i in (1, 2, 3, 4)]
        res = run_scenario(scenario, [("steering.law", law), ("cmg.gimbal_angle0", sigma0), *extra.get(law, [])],
                           out_dir=Path(folder) / "check_run", step=0.01, stop_time=4.0, figures=False,
                           compare_reference=False, inputs={"steering.torque_cmd": [float(r[f"tau{i}"]) for i in (1, 2, 3)]})
        same = int(res.score.goal_met) == int(r["goal_planned"])
        agree += same
        print(f"law {law} draw {r['draw']}: planned {r['goal_planned']}, co-simulated {int(res.score.goal_met)}"
              + ("" if same else "  <- differs"), flush=True)
    print(f"{agree}/{len(moved)} planned starts give the same goal_met through the FMUs")
    return 0 if agree == len(moved) else 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--laws", default="4,0,2,8,1")
    ap.add_argument("--ds", type=float, default=0.1, help="candidate spacing along the manifold, rad")
    ap.add_argument("--sweep", default=str(ROOT / "sweeps/benchmark_open_loop.toml"))
    ap.add_argument("--benchmark", default=str(ROOT / "out/benchmark_open_loop"))
    ap.add_argument("--tuned", default=str(ROOT / "out/benchmark_dsea_tuned"))
    ap.add_argument("--out", default="out/preferred_angles")
    ap.add_argument("--fixed", type=float, metavar="X",
                    help="instead: the goal from the one start (X, -X, X, -X) rad for every direction (no plan)")
    ap.add_argument("--check", metavar="DIR",
                    help="instead: co-simulate (the FMUs, as the benchmark does) every direction of DIR/runs.csv "
                         "whose plan moved the start, from the planned start, and compare goal_met")
    a = ap.parse_args(argv)
    if a.check:
        return check_cosim(Path(a.check))
    laws = [int(x) for x in a.laws.split(",")]
    dirs = directions(Path(a.sweep), a.runs)
    bench = benchmark_rows(Path(a.benchmark), {0, 1, 2, 3, 4, 5, 6, 7})   # its law 8 is the paper's setting
    bench.update(benchmark_rows(Path(a.tuned), {8}))
    if a.fixed is not None:
        from cmgphysics.planning import score_start
        from orchestrator.report import mcnemar_exact
        s0 = a.fixed * np.array([1.0, -1.0, 1.0, -1.0])
        for law in laws:
            met = [bool(score_start(pyramid(1.0), law, tau, s0, PARAMS.get(law, SteeringParams())).goal_met)
                   for tau in dirs]
            line = (f"law {law} {LAWS[law].name} from ({a.fixed}, -{a.fixed}, {a.fixed}, -{a.fixed}) rad: "
                    f"goal met {frac(sum(met), len(dirs))}")
            if all((law, d) in bench for d in range(len(dirs))):     # paired with the co-simulated sigma = 0
                start = [bench[(law, d)]["goal_met"] == "1" for d in range(len(dirs))]
                won = sum(m and not s for m, s in zip(met, start))
                lost = sum(s and not m for m, s in zip(met, start))
                line += (f"; against the benchmark's runs from sigma = 0 ({frac(sum(start), len(dirs))}): "
                         f"{won} won, {lost} lost, exact McNemar p = {mcnemar_exact(won, lost):.2g}")
            print(line, flush=True)
        return 0
    arr = pyramid(1.0)
    t0 = time.perf_counter()
    manifold = null_manifold(arr, np.zeros(4))
    t_manifold = time.perf_counter() - t0
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    fields = ["law", "draw", "tau1", "tau2", "tau3", "goal_start", "goal_benchmark", "goal_planned",
              "t_reach_start", "t_reach_planned", "err_to_95_start", "err_to_95_planned", "arc_rad",
              "reposition_s", "candidates", "plan_wall_s", "pref1", "pref2", "pref3", "pref4"]
    rows = []
    cpu0 = time.process_time()
    with open(out / "runs.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for law in laws:
            params = PARAMS.get(law, SteeringParams())
            for d, tau in enumerate(dirs):
                t1 = time.perf_counter()
                p = plan(arr, law, tau, np.zeros(4), params, manifold=manifold, ds=a.ds)
                wall = time.perf_counter() - t1
                b = bench.get((law, d))
                gb = None
                if b is not None:
                    assert np.allclose([float(b[f"{KEY}[{i}]"]) for i in (1, 2, 3)], tau, atol=1e-14)
                    gb = int(b["goal_met"])
                row = {"law": law, "draw": d, "tau1": tau[0], "tau2": tau[1], "tau3": tau[2],
                       "goal_start": int(p.start.goal_met), "goal_benchmark": gb,
                       "goal_planned": int(p.best.goal_met), "t_reach_start": p.start.score.t_reach,
                       "t_reach_planned": p.best.score.t_reach,
                       "err_to_95_start": round(p.start.score.time_err_gt_to_reach, 3),
                       "err_to_95_planned": round(p.best.score.time_err_gt_to_reach, 3),
                       "arc_rad": round(p.arc_length, 6), "reposition_s": round(p.reposition_time, 6),
                       "candidates": len(p.evaluated), "plan_wall_s": round(wall, 4),
                       **{f"pref{i + 1}": round(float(x), 9) for i, x in enumerate(p.preferred)}}
                w.writerow(row)
                fh.flush()
                rows.append(row)
            print(f"law {law} done, CPU so far {time.process_time() - cpu0:.0f} s", flush=True)

    lines = [f"# Preferred gimbal angles on the benchmark's first {a.runs} directions (in-process)", "",
             f"sigma0 = 0; its null manifold (h = 0): {manifold.describe().replace(chr(10), '; ')}; traced in "
             f"{t_manifold:.2f} s, once for every request.  Candidates every {a.ds} rad of arc length "
             f"({p.available} on the loop), tried nearest first.", "",
             "| law | goal from sigma = 0 | in-process = co-simulation | goal from the planned start | "
             "repositioned | repositioning time: median / max (of those moved) | candidates scored: mean / max | "
             "planning wall time per maneuver: median / mean / max |",
             "|---|---|---|---|---|---|---|---|"]
    for law in laws:
        r = [x for x in rows if x["law"] == law]
        n = len(r)
        ks = sum(x["goal_start"] for x in r)
        kp = sum(x["goal_planned"] for x in r)
        cmp = [x for x in r if x["goal_benchmark"] is not None]
        agree = sum(x["goal_benchmark"] == x["goal_start"] for x in cmp)
        moved = [x["reposition_s"] for x in r if x["arc_rad"] > 0]
        cand = [x["candidates"] for x in r]
        wall = [x["plan_wall_s"] for x in r]
        mv = f"{np.median(moved):.3f} s / {max(moved):.3f} s" if moved else "-"
        lines.append(f"| {law} {LAWS[law].name} | {frac(ks, n)} | {agree}/{len(cmp)} | {frac(kp, n)} | "
                     f"{len(moved)} | {mv} | {np.mean(cand):.1f} / {max(cand)} | "
                     f"{np.median(wall):.2f} / {np.mean(wall):.2f} / {max(wall):.1f} s |")
    lines += ["", f"CPU time of the whole measurement: {time.process_time() - cpu0:.0f} s.",
              "Fractions with their 95 % Wilson interval.  The planned start is never worse than sigma = 0 "
              "(sigma = 0 is the first candidate, kept when it meets the goal), so every direction that "
              "changes goes from missed to met."]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
