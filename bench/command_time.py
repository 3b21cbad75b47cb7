"""How long a short run's whole `cmgsim run` command takes next to its co-simulation.

The command is timed from its start to its exit (a process of its own: the interpreter, the imports,
the set-up, the steps, the summary, the monolithic reference, the figure); its co-simulation is what
summary.json's wall_time_s says (the FMUs' set-up and the steps).  Each way is run REPEATS times, the
ways taking turns so that the machine's drift spreads over all of them; the table gives medians.
Run: .venv/bin/python bench/command_time.py [--repeats N] [SCENARIO ...]
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: short runs: the thesis's open-loop case (4 s at 5 ms) and the first 10 s of the closed-loop slew
SCENARIOS = ["scenarios/sim1_constant_torque.toml", "scenarios/rest_to_rest.toml --stop 10"]
#: the ways each scenario is run: what `cmgsim run` does by default, without the reference, and without
#: the figure too
WAYS = {"cmgsim run": [], "cmgsim run --no-reference": ["--no-reference"],
        "cmgsim run --no-reference --no-figure": ["--no-reference", "--no-figure"]}
REPEATS = 5


def timed(args: list[str], out: Path) -> tuple[float, float] | None:
    """(the command's time, its co-simulation's time), s; None if this cmgsim has no such option (an
    older version, timed for comparison)."""
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "orchestrator.cli", "run", *args, "--out", str(out)], cwd=ROOT,
                       capture_output=True, text=True)
    total = time.perf_counter() - t0
    if r.returncode == 2 and "unrecognized arguments" in r.stderr:
        return None
    if r.returncode != 0:
        raise SystemExit(f"cmgsim run {' '.join(args)}: exit {r.returncode}: {r.stderr.strip()}")
    return total, json.loads((out / "summary.json").read_text())["wall_time_s"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="*", default=SCENARIOS, help="scenario and options, as one argument each")
    ap.add_argument("--repeats", type=int, default=REPEATS)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for scenario in args.scenario:
            timed(scenario.split(), Path(tmp) / "warm-up")        # FMUs built, files cached
            times = {way: [] for way in WAYS}
            for k in range(args.repeats):
                for way, extra in WAYS.items():
                    times[way].append(timed(scenario.split() + extra, Path(tmp) / f"{k}"))
            print(f"{scenario}: medians of {args.repeats} runs")
            print("| way | command (s) | co-simulation (s) | command - co-simulation (s) | command / co-simulation |")
            print("|---|---|---|---|---|")
            for way, rows in times.items():
                if None in rows:
                    print(f"| {way} | n/a: not an option of this cmgsim | | | |")
                    continue
                total, cosim = (statistics.median(x) for x in zip(*rows))
                print(f"| {way} | {total:.2f} | {cosim:.2f} | {statistics.median(t - c for t, c in rows):.2f} | "
                      f"{statistics.median(t / c for t, c in rows):.1f} |")
            print()


if __name__ == "__main__":
    main()
