"""The intervals and paired tests of docs/steering_benchmark.md that compare runs across sweeps, or
fractions `cmgsim report` does not tabulate, from the benchmark sweeps' runs.csv files (read only; the
runs of the open loop's dimple directions are run again on the monolithic sampled loop to score them
against the hull's distance, see dimples_against_the_hull).

    PYTHONPATH=. .venv/bin/python sweeps/benchmark_statistics.py [--out out]

OUT holds the sweeps' output folders, named as in the docs' commands (out/benchmark_open_loop, ...);
a folder that is missing is skipped.  Every fraction is printed with its 95 % Wilson interval and
every comparison as the exact McNemar test of the directions (or starts, or slews) where exactly one
of the two met the goal: the statistics of orchestrator.report.  Runs are paired by their draw and
their drawn values, which the sweeps share by their seed.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from orchestrator.report import fraction_text, load_runs, mcnemar_exact, switching_goal, trapped_internal

#: the grid values that select a setting within a tuning sweep (read as numbers)
SETTINGS = ("steering.sda_sv_min", "steering.dsea_d0", "steering.C", "steering.p", "steering.alpha0")


def goal(r: dict) -> bool:
    return r["goal_met"] == 1


def reached(r: dict) -> bool:
    return r["t_reach_95"] is not None and r["goal_met"] is not None and r["t_reach_95"] <= 4.0


def internal(r: dict) -> bool:
    return (r["n_internal"] or 0) > 0


def _key(r: dict) -> tuple:
    """What two runs of different laws or sweeps share when they ran the same draw."""
    return (r["draw"], r.get("steering.torque_cmd[1]"), r.get("cmg.gimbal_angle0[1]"), r.get("slew.axis[1]"))


class Sweeps:
    def __init__(self, out: Path):
        self.out, self.cache = out, {}

    def runs(self, name: str, **where) -> list[dict] | None:
        if name not in self.cache:
            if not (self.out / name / "runs.csv").is_file():
                print(f"({self.out / name}: no runs.csv, skipped)")
                self.cache[name] = None
            else:
                rows = [r for r in load_runs(self.out / name) if not r["outcome"].startswith("failed")]
                for r in rows:
                    r["draw"] = int(r["draw"])
                    r.update({k: float(r[k]) for k in SETTINGS if k in r})
                self.cache[name] = rows
        rows = self.cache[name]
        return None if rows is None else [r for r in rows if all(r.get(k) == v for k, v in where.items())]


def fraction(label: str, rows, success=goal):
    if rows is not None:
        print(f"  {label}: {fraction_text(sum(map(success, rows)), len(rows))}")


def pair(label: str, a, b, success=goal):
    """A against B on the draws both ran: pairs, A-only, B-only and the exact McNemar p-value."""
    if a is None or b is None:
        return
    ma, mb = {_key(r): success(r) for r in a}, {_key(r): success(r) for r in b}
    common = ma.keys() & mb.keys()
    a_only = sum(ma[k] and not mb[k] for k in common)
    b_only = sum(mb[k] and not ma[k] for k in common)
    print(f"  {label}: {len(common)} pairs, A-only {a_only}, B-only {b_only}, p = {mcnemar_exact(a_only, b_only):.2g}")


def hull_ratios(rows) -> dict:
    """{draw: rho_true / rho_hull along the run's request} for the 4-CMG pyramid at h = 1 N.m.s
    (cmgphysics.envelope.hull_ratio), one per draw (every law of a draw has the same direction)."""
    from cmgphysics.envelope import hull_ratio
    from cmgphysics.kinematics import pyramid
    arr, out = pyramid(1.0), {}
    for r in rows:
        if r["draw"] not in out:
            out[r["draw"]] = hull_ratio(arr, [float(r[f"steering.torque_cmd[{i}]"]) for i in (1, 2, 3)])
    return out


def dimples(name: str, rows, laws) -> None:
    """The physical limit against the hull (the fraction of the sweep's directions where rho_true >=
    GOAL_REACH rho_hull), and per law how many of its failures of the goal lie where rho_true < GOAL_REACH
    rho_hull: there a request held exactly stays on its ray and cannot reach GOAL_REACH of the hull."""
    from cmgphysics.thresholds import GOAL_REACH
    if rows is None:
        return
    ratio = hull_ratios(rows)
    print(f"  {name}: rho_true >= {GOAL_REACH} rho_hull in "
          f"{fraction_text(sum(x >= GOAL_REACH for x in ratio.values()), len(ratio))} of the directions")
    for law in laws:
        failed = [r for r in rows if r["law"] == law and not goal(r)]
        print(f"  {name} law {law}: {len(failed)} failures, {sum(ratio[r['draw']] < GOAL_REACH for r in failed)} "
              f"of them where rho_true < {GOAL_REACH} rho_hull")


def dimples_against_the_hull(rows, ratio) -> None:
    """Per law, its failures in the directions where rho_true < GOAL_REACH rho_hull when the goal is
    judged against the hull's distance (as before issue 25) and against the true envelope.  The runs of
    those directions are run again on the monolithic sampled loop (cmgphysics.planning.simulate_sampled,
    the co-simulation's steps; the goal it gives against the true envelope is compared with runs.csv)
    and scored both ways (cmgphysics.scoring.score with extent = the hull's distance)."""
    from dataclasses import replace

    import numpy as np

    from cmgphysics.kinematics import pyramid
    from cmgphysics.planning import simulate_sampled
    from cmgphysics.scoring import score
    from cmgphysics.singularity import hull_radial_extent
    from cmgphysics.steering import SteeringParams
    from cmgphysics.thresholds import GOAL_REACH
    arr = pyramid(1.0)
    base = SteeringParams(sda_sv_min=0.25)                  # benchmark_open_loop.toml's parameters
    for law in range(9):
        params = replace(base, C=1.25, p=1.5) if law == 4 else base
        runs = [r for r in rows if r["law"] == law and ratio[r["draw"]] < GOAL_REACH]
        hull = true = agree = 0
        for r in runs:
            d = [float(r[f"steering.torque_cmd[{i}]"]) for i in (1, 2, 3)]
            run = simulate_sampled(arr, law, d, 4.0, 0.01, np.zeros(4), params)
            args = (run.t, run.sigma, run.requested, run.delivered, run.h, arr)
            met = score(*args).goal_met
            hull += not score(*args, extent=hull_radial_extent).goal_met
            true += not met
            agree += met == goal(r)
        print(f"  law {law}: of its {len(runs)} runs there, {hull} fail the goal against the hull, {true} against "
              f"the true envelope (the sampled loop's goal agrees with runs.csv in {agree})")


def failure_class(r: dict) -> str:
    """How a run missed the goal, as the benchmark classes it: not at 95 % of the envelope by 4 s (trapped
    at an internal singularity, or not), or there but with more than 0.8 s of error above 10 % on the way
    (the class of the encounter that cost it: its first)."""
    if not reached(r):
        return f"not reached: trapped at an internal {r['trapped']} singularity" if trapped_internal(r) else "not reached"
    return f"reached, error time {r['time_err_to_95']:.2f} s on the way (first encounter {r['first_encounter_class']})"


def paired_values(label: str, a, b, column: str) -> None:
    """A against B, run by run, on a continuous column: the median difference, how many runs A is lower,
    equal or higher, and the two-sided Wilcoxon signed-rank p-value (scipy) of the differences."""
    if a is None or b is None:
        return
    from scipy.stats import wilcoxon
    ma = {_key(r): r[column] for r in a if r[column] is not None}
    mb = {_key(r): r[column] for r in b if r[column] is not None}
    common = sorted(ma.keys() & mb.keys())
    d = [ma[k] - mb[k] for k in common]
    lower, higher = sum(x < 0 for x in d), sum(x > 0 for x in d)
    p = wilcoxon(d).pvalue if lower + higher else 1.0
    d.sort()
    print(f"  {label}: {len(common)} pairs, median A - B {d[len(d) // 2]:.3g}, A lower in {lower}, equal in "
          f"{len(d) - lower - higher}, higher in {higher}; Wilcoxon p = {p:.2g}")


def predictive(s: Sweeps) -> None:
    """The predictive law (9) against DSEA at its default (8), paired, on the benchmark_predictive_* sweeps."""
    sets = {"benchmark_predictive_open_loop": "from sigma = 0",
            "benchmark_predictive_zero_momentum_starts": "from random zero-momentum starts",
            "benchmark_predictive_hyperbolic_start": "from the hyperbolic start"}
    for name, what in sets.items():
        pred, dsea = s.runs(name, law=9), s.runs(name, law=8)
        if pred is None:
            continue
        print(f"The predictive law {what} ({name})")
        for law, rows in ((9, pred), (8, dsea)):
            fraction(f"law {law} goal, all", rows)
            fraction(f"law {law} goal, draws 0-99", [r for r in rows if r["draw"] < 100])
            fraction(f"law {law} goal, draws 100-999", [r for r in rows if r["draw"] >= 100])
            fraction(f"law {law} trapped at an internal singularity", rows, trapped_internal)
        pair("9 against 8", pred, dsea)
        pair("9 against 8, draws 100-999", [r for r in pred if r["draw"] >= 100], [r for r in dsea if r["draw"] >= 100])
        for law, rows in ((9, pred), (8, dsea)):
            for r in rows:
                if not goal(r):
                    print(f"    law {law} missed draw {r['draw']}: {failure_class(r)}")
    closed = "benchmark_predictive_closed_loop"
    pred, dsea = s.runs(closed, law=9), s.runs(closed, law=8)
    if pred is not None:
        print(f"The predictive law in closed loop ({closed})")
        for law, rows in ((9, pred), (8, dsea)):
            fraction(f"law {law} completed (settled within 1 deg)", rows, lambda r: r["settling_time"] is not None)
            fraction(f"law {law} runs with an internal encounter", rows, internal)
        for column in ("settling_time", "settling_delay", "final_att_error"):
            paired_values(f"9 against 8: {column}", pred, dsea, column)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="out", help="the folder holding the sweeps' output folders")
    s = Sweeps(Path(ap.parse_args(argv).out))
    bench = "benchmark_open_loop"

    print("Open loop: each regularized inverse against every other law (goal)")
    for a in (1, 2, 7):
        for b in (0, 3, 4, 5, 6, 8):
            pair(f"{a} against {b}", s.runs(bench, law=a), s.runs(bench, law=b))
    fraction("the extended Jacobian stalled", s.runs(bench, law=3), lambda r: r["outcome"] == "stalled")

    print("The dimples: failures of the goal where the true envelope is below 95 % of the hull's distance")
    dimples(bench, s.runs(bench), range(9))
    if s.runs(bench) is not None:
        dimples_against_the_hull(s.runs(bench), hull_ratios(s.runs(bench)))
    dimples("benchmark_dsea_tuned", s.runs("benchmark_dsea_tuned"), (8,))
    for name in ("benchmark_other_starts_1000", "benchmark_hyperbolic_start_1000"):
        dimples(name, s.runs(name), (1, 8))

    print("Other starts: reached 95 % of the envelope by 4 s; DSEA and SDA at the paper's setting")
    for name in ("benchmark_zero_momentum_starts", "benchmark_hyperbolic_start"):
        for law in range(9):
            fraction(f"{name} law {law}", s.runs(name, law=law), reached)
        for a in (6, 8):
            for b in (3, 5):
                pair(f"{name}: {a} against {b}", s.runs(name, law=a), s.runs(name, law=b))
    for name in ("benchmark_other_starts_1000", "benchmark_hyperbolic_start_1000"):
        fraction(f"{name} DSEA (sda_sv_min = 0.05)", s.runs(name, law=8), reached)

    print("Closed loop: runs with an internal encounter")
    for law in (0, 1, 4, 7, 8):
        fraction(f"law {law}", s.runs("benchmark_closed_loop", law=law), internal)

    print("DSEA tuning (goal, of the first 100 directions)")
    setting = lambda sv, d0: s.runs("dsea_tuning", **{"steering.sda_sv_min": sv, "steering.dsea_d0": d0})
    for sv in (0.05, 0.10, 0.15, 0.25):
        for d0 in (3.0, 6.0):
            fraction(f"sda_sv_min = {sv}, d0 = {d0}", setting(sv, d0))
        pair(f"sda_sv_min = {sv}: d0 = 3 against 6", setting(sv, 3.0), setting(sv, 6.0))
    for sv in (0.10, 0.15, 0.25):
        pair(f"d0 = 3: sda_sv_min = 0.05 against {sv}", setting(0.05, 3.0), setting(sv, 3.0))

    print("The thesis's law over C and p (goal, of the first 100 directions)")
    for C in (0.5, 1.0, 2.0, 4.0):
        for p in (0.5, 1.0, 1.5, 2.0):
            fraction(f"C = {C}, p = {p}", s.runs("thesis_law_tuning", **{"steering.C": C, "steering.p": p}))
    best = s.runs("thesis_law_tuning", **{"steering.C": 2.0, "steering.p": 1.0})
    first = None if s.runs(bench) is None else [r for r in s.runs(bench) if r["draw"] < 100]
    if first is not None:
        fraction("benchmark setting C = 1.25, p = 1.5", [r for r in first if r["law"] == 4])
        pair("C = 2, p = 1 against SR", best, [r for r in first if r["law"] == 1])
        pair("C = 2, p = 1 against C = 1.25, p = 1.5", best, [r for r in first if r["law"] == 4])
    pair("C = 2, p = 1 against DSEA, sda_sv_min = 0.05", best, setting(0.05, 3.0))

    print("The SR inverse over alpha0 (goal, of the first 100 directions)")
    default = s.runs("sr_tuning", **{"steering.alpha0": 0.01})
    for a in (0.002, 0.005, 0.01, 0.02, 0.05):
        fraction(f"alpha0 = {a}", s.runs("sr_tuning", **{"steering.alpha0": a}))
        if a != 0.01:
            pair(f"alpha0 = 0.01 against {a}", default, s.runs("sr_tuning", **{"steering.alpha0": a}))

    predictive(s)

    print("DSEA with sda_sv_min = 0.05 on all 1000 directions")
    tuned = s.runs("benchmark_dsea_tuned")
    fraction("goal", tuned)
    fraction("reached 95 % by 4 s", tuned, reached)
    if tuned is not None and s.runs(bench) is not None:
        later = [r for r in tuned if r["draw"] >= 100]
        fraction("goal, directions 100-999", later)
        fraction("SR, directions 100-999", [r for r in s.runs(bench, law=1) if r["draw"] >= 100])
        for b in (0, 1, 4, 7, 8):
            pair(f"tuned DSEA against {b}", tuned, s.runs(bench, law=b))
            pair(f"  on directions 100-999", later, [r for r in s.runs(bench, law=b) if r["draw"] >= 100])

    print("Switching requests (benchmark_switching: the switching goal, docs/sweeps.md)")
    switching = "benchmark_switching"
    # the runs of draws 100-999: the predictive law may be tuned on the first 100 (issue 26)
    later = lambda law: [r for r in s.runs(switching, law=law) if r["draw"] >= 100] or None  # noqa: E731
    if s.runs(switching) is not None:
        for law in (8, 9):
            fraction(f"law {law}", s.runs(switching, law=law), switching_goal)
            fraction(f"law {law}, draws 100-999", later(law), switching_goal)
        pair("9 against 8", s.runs(switching, law=9), s.runs(switching, law=8), switching_goal)
        pair("  on draws 100-999", later(9), later(8), switching_goal)
    return 0


if __name__ == "__main__":
    sys.exit(main())
