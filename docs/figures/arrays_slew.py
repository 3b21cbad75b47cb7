"""The thesis's rest-to-rest slew on three arrays of equal total momentum: docs/figures/arrays_slew.png and
the table of docs/arrays.md.

    python docs/figures/arrays_slew.py [--out out/arrays_slew]     # from the project root, in its venv

Runs (co-simulations, through the FMUs; each is skipped when OUT/<key>/summary.json exists) the 4-CMG
pyramid of scenarios/rest_to_rest.toml with DSEA (--set steering.law=dsea) and scenarios/pyramid6_slew.toml
and roof6_slew.toml, which pick their arrays in [array], then plots |h|, the torque error and
m / m(sigma = 0) of each.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

#: (label, scenario, overrides) of each array
RUNS = {
    "pyramid4": ("4-CMG pyramid, 4 x 1.15 N.m.s", "rest_to_rest.toml", [("steering.law", "dsea")]),
    "pyramid6": ("6-CMG pyramid, 6 x 0.7667 N.m.s", "pyramid6_slew.toml", []),
    "roof6": ("3-pair roof, 6 x 0.7667 N.m.s", "roof6_slew.toml", []),
}


def main(argv=None) -> int:
    from orchestrator.results import column
    from orchestrator.run import run_scenario
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="out/arrays_slew", help="folder of the three runs")
    p.add_argument("--fmus", default="build/fmus", help="folder of the FMUs (built there when missing)")
    args = p.parse_args(argv)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
    rows = []
    for key, (label, scenario, overrides) in RUNS.items():
        out = Path(args.out) / key
        if not (out / "summary.json").is_file():
            run_scenario(ROOT / "scenarios" / scenario, overrides, out, fmu_dir=args.fmus, figures=False)
        s = json.loads((out / "summary.json").read_text())
        names = (out / "result.csv").open().readline().strip().split(",")
        data = np.loadtxt(out / "result.csv", delimiter=",", skiprows=1)
        t = data[:, 0]
        h = np.linalg.norm(column(names, data, "cmg.h"), axis=1)
        err = np.linalg.norm(column(names, data, "cmg.torque") - column(names, data, "steering.torque_cmd"), axis=1)
        m = column(names, data, "steering.m")
        axes[0].plot(t, h, label=label)
        axes[1].plot(t, err, label=label)
        axes[2].plot(t, m / m[0], label=label)
        rows.append((key, s))
    axes[0].set_ylabel("|h| (N.m.s)")
    axes[1].set_ylabel("|torque - request| (N.m)")
    axes[2].set_ylabel("m / m(0)")
    axes[2].set_yscale("log")
    axes[2].set_xlabel("time (s)")
    axes[0].legend()
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.set_xlim(0, 20)
    fig.suptitle("90 deg rest-to-rest slew, equal total wheel momentum 4.6 N.m.s, DSEA")
    fig.tight_layout()
    path = ROOT / "docs" / "figures" / "arrays_slew.png"
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")
    print("| array | min m / m(0) | torque error RMS / peak (of the request) | peak abs(h) (N.m.s) | final attitude error (rad) |")
    for key, s in rows:
        names = (Path(args.out) / key / "result.csv").open().readline().strip().split(",")
        data = np.loadtxt(Path(args.out) / key / "result.csv", delimiter=",", skiprows=1)
        m = column(names, data, "steering.m")
        print(f"| {key} | {m.min() / m[0]:.3g} | {s['torque_err_rms']:.2g} / {s['torque_err_peak']:.2g} | "
              f"{s['max_h']:.3f} | {s['final_att_error']:.2g} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
