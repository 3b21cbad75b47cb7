"""The shipped random-directions sweep (sweeps/laws_random_directions.toml: the thesis's laws 0-5 on
unit torques in random directions, open loop, 4 s at 5 ms), timed as a user runs it: `cmgsim sweep`
with a local pool of worker processes.

Prints the sweep's own time for the runs (set-up excluded), the median time per run of each law from
runs.csv, and the calibration loop of cosim_overhead.py before and after.  ``--against REV`` runs the
same runs with the code of another git revision too (a git worktree of this repository, built and run
with this venv), alternating the two ``--rounds`` times so that the machine's drift falls on both, and
compares the rows: the varied values and every outcome column but wall_time_s, the discrete ones
(outcome, classes, counts, goal) exactly.

Run: .venv/bin/python bench/sweep_random_directions.py [--limit 600] [--workers 2] [--against REV] [--rounds 2]
"""
from __future__ import annotations

import argparse
import csv
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.cosim_overhead import calibration  # noqa: E402

SWEEP = "sweeps/laws_random_directions.toml"
#: the columns compared exactly: what a run's outcome is, rather than a measured value
DISCRETE = ("outcome", "n_encounters", "n_internal", "first_encounter_class", "trapped", "goal_met")


def sweep(tree: Path, out: Path, limit: int, workers: int) -> float:
    """Seconds `cmgsim sweep` reports for the runs, with the code of ``tree`` (its own FMUs, built there)."""
    cmd = [sys.executable, "-m", "orchestrator.cli", "sweep", SWEEP, "--out", str(out), "--workers", str(workers),
           "--limit", str(limit)]
    done = subprocess.run(cmd, cwd=tree, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} (in {tree}) failed:\n{done.stderr[-2000:]}")
    found = re.findall(r"in ([0-9.]+) s on", done.stdout.replace("\r", "\n"))
    if not found:
        raise SystemExit(f"no time in the output of {' '.join(cmd)}:\n{done.stdout[-1000:]}")
    return float(found[-1])


def rows(out: Path) -> dict[str, dict]:
    with open(out / "runs.csv", newline="") as f:
        return {r["run_id"]: r for r in csv.DictReader(f)}


def per_law(table: dict[str, dict]) -> dict[str, float]:
    laws = sorted({r["law"] for r in table.values()}, key=int)
    return {law: statistics.median(float(r["wall_time_s"]) for r in table.values() if r["law"] == law) for law in laws}


def compare(a: dict[str, dict], b: dict[str, dict]) -> str:
    """Rows of two runs of the sweep: how many are identical, have the same discrete outcome, and how far
    the other values are apart."""
    common = [c for c in next(iter(a.values())) if c in next(iter(b.values())) and c != "wall_time_s"]
    same = sum(all(a[k][c] == b[k][c] for c in common) for k in a)
    discrete = [c for c in common if c in DISCRETE or c.startswith("n_")]
    outcome = sum(all(a[k][c] == b[k][c] for c in discrete) for k in a)
    rel = []
    for k in a:
        for c in common:
            if a[k][c] != b[k][c] and c not in discrete:
                try:
                    x, y = float(a[k][c]), float(b[k][c])
                except ValueError:
                    continue
                rel.append(abs(x - y) / max(abs(x), abs(y)))
    spread = f"; the other values differ in {len(rel)} cells, by a median {statistics.median(rel):.1e} " \
             f"(relative), at most {max(rel):.1e}" if rel else ""
    return f"{len(a)} rows: {same} identical, {outcome} with the same discrete outcome{spread}"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--limit", type=int, default=600, help="the first runs of the sweep (default 600 of 3000)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--against", metavar="REV", help="a git revision to time and compare against")
    ap.add_argument("--rounds", type=int, default=1, help="rounds of the two, alternating (with --against)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        trees = {"this tree": ROOT}
        if args.against:
            other = tmp / "against"
            subprocess.run(["git", "worktree", "add", "--detach", str(other), args.against], cwd=ROOT, check=True,
                           capture_output=True)
            trees[args.against] = other
        try:
            print(f"calibration loop: {calibration():.1f} ms")
            times = {name: [] for name in trees}
            for r in range(args.rounds if args.against else 1):
                for name, tree in trees.items():
                    times[name].append(sweep(tree, tmp / f"{r}-{name}", args.limit, args.workers))
                    print(f"  round {r + 1}, {name}: {times[name][-1]:.1f} s for {args.limit} runs", flush=True)
            print(f"calibration loop: {calibration():.1f} ms")
            for name in trees:
                laws = per_law(rows(tmp / f"0-{name}"))
                print(f"{name}: median {statistics.median(times[name]):.1f} s; per run, by law: "
                      + ", ".join(f"{law} {t:.3f} s" for law, t in laws.items()))
            if args.against:
                ratios = [b / a for a, b in zip(times["this tree"], times[args.against])]
                print(f"{args.against} / this tree: " + ", ".join(f"{x:.2f}" for x in ratios)
                      + f" (median {statistics.median(ratios):.2f})")
                print(compare(rows(tmp / f"0-{args.against}"), rows(tmp / "0-this tree")))
        finally:
            if args.against:
                subprocess.run(["git", "worktree", "remove", "--force", str(tmp / "against")], cwd=ROOT,
                               capture_output=True)


if __name__ == "__main__":
    main()
