"""The predictive law (9) beside DSEA (8) through the FMUs: how smooth its commands are, one request traced,
and the two literature cases of docs/steering_benchmark.md.

Reproduces docs/figures/predictive_law.png, docs/figures/predictive_cases.png and the smoothness and case
figures of docs/steering_benchmark.md (section "The predictive law"):

    python docs/figures/predictive_law.py out/benchmark_predictive_open_loop     # from the project root, in its venv

The folder is the sweep of sweeps/benchmark_predictive_open_loop.toml; its runs.csv gives the requests (the
first RUNS draws) and the run traced (the first draw where DSEA misses the goal and law 9 meets it).
"""
from __future__ import annotations

import csv
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
RUNS = 100                  # the first draws of the set, replayed for the smoothness figures
JUMP = 1.0                  # rad/s: a change of the commanded rates larger than this in one 10 ms step
LAWS = {8: "DSEA (8)", 9: "predictive (9)"}


def replay(law: int, torque, out: Path, scenario="scenarios/sim1_constant_torque.toml", overrides=(), stop=4.0):
    """(t, columns, data) of one run of the scenario through the FMUs with the law (sweep settings:
    10 ms, DSEA's default damping)."""
    from orchestrator.run import run_scenario
    settings = [("steering.law", law), ("steering.sda_sv_min", 0.05), *overrides]
    inputs = None if torque is None else {"steering.torque_cmd": list(torque)}
    res = run_scenario(ROOT / scenario, settings, out_dir=out, step=0.01, stop_time=stop, figures=False,
                       compare_reference=False, inputs=inputs, rows_in_file=False)
    return res


def jumps(res) -> tuple[int, float]:
    """(steps whose commanded rates change by more than JUMP, the largest change per second)."""
    from orchestrator.results import column
    rate = column(res.columns, res.data, "steering.gimbal_rate_cmd")
    t = res.data[:, 0]
    d = np.linalg.norm(np.diff(rate, axis=0), axis=1)
    return int(np.sum(d > JUMP)), float(np.max(d / np.diff(t)))


def main(folder: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from orchestrator.plots import save_figure
    from orchestrator.results import column
    rows = list(csv.DictReader(open(folder / "runs.csv", encoding="utf-8")))
    by = {(int(r["law"]), int(r["draw"])): r for r in rows}
    draws = sorted({int(r["draw"]) for r in rows})[:RUNS]
    tmp = Path(tempfile.mkdtemp(prefix="predictive_law_"))
    stats = {law: [] for law in LAWS}
    for d in draws:
        torque = [float(by[8, d][f"steering.torque_cmd[{i}]"]) for i in (1, 2, 3)]
        for law in LAWS:
            stats[law].append(jumps(replay(law, torque, tmp / f"{law}_{d}")))
    for law, name in LAWS.items():
        n = np.array([s[0] for s in stats[law]])
        peak = np.array([s[1] for s in stats[law]])
        print(f"{name}: first {len(draws)} draws: steps with |d rate| > {JUMP} rad/s: median {np.median(n):.0f}, "
              f"95th percentile {np.percentile(n, 95):.0f}, max {n.max()}; runs with none {np.sum(n == 0)}; "
              f"largest rate change median {np.median(peak):.0f} rad/s^2, max {peak.max():.0f}")

    # one request traced: the first draw DSEA misses and law 9 meets
    traced = next(d for d in sorted({int(r["draw"]) for r in rows})
                  if by[8, d]["goal_met"] == "0" and by[9, d]["goal_met"] == "1")
    torque = [float(by[8, traced][f"steering.torque_cmd[{i}]"]) for i in (1, 2, 3)]
    fig, ax = plt.subplots(3, 2, figsize=(10, 7.5), sharex=True)
    for col, law in enumerate(LAWS):
        res = replay(law, torque, tmp / f"traced_{law}")
        c, data, t = res.columns, res.data, res.data[:, 0]
        tau = np.array(torque)
        delivered = column(c, data, "steering.torque_out")
        err = np.linalg.norm(delivered - tau, axis=1) / np.linalg.norm(tau)
        ax[0, col].plot(t, res.score.reach, "C0")
        ax[0, col].axhline(0.95, color="k", lw=0.6, ls=":")
        ax[1, col].plot(t, err, "C3")
        ax[1, col].axhline(0.1, color="k", lw=0.6, ls=":")
        ax[2, col].plot(t, column(c, data, "steering.gimbal_rate_cmd"), lw=0.9)
        ax[0, col].set_title(f"{LAWS[law]}: goal {'met' if by[law, traced]['goal_met'] == '1' else 'missed'}",
                             fontsize=9)
        ax[2, col].set_xlabel("t, s")
    for a, label in zip(ax[:, 0], ("reach (h . r) / rho(r)", "torque error |e| / |tau|", "gimbal rates, rad/s")):
        a.set_ylabel(label)
    for a in ax.flat:
        a.grid(alpha=0.3)
    fig.suptitle(f"Draw {traced} of the sigma = 0 set: unit torque along ({torque[0]:.3f}, {torque[1]:.3f}, "
                 f"{torque[2]:.3f}), 4-CMG pyramid, 100 Hz", fontsize=10)
    save_figure(fig, ROOT / "docs/figures/predictive_law.png")
    print(f"traced draw {traced}")

    # the literature cases: Valk et al. 2018 (open loop) and Wie et al. 2001 (closed loop, both starts)
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.8))
    for law, style in zip(LAWS, ("C0", "C3")):
        res = replay(law, None, tmp / f"valk_{law}", "scenarios/valk2018_x_torque.toml", stop=6.0,
                     overrides=[("steering.sda_sv_min", 0.25)])
        x = column(res.columns, res.data, "cmg.torque")[:, 0]
        ax[0].plot(res.data[:, 0], x, style, label=LAWS[law])
        print(f"Valk 2018, {LAWS[law]}: x torque min {x[res.data[:, 0] < 3.5].min():.2f} N.m on 0-3.5 s; "
              f"below 9 N.m for {0.01 * np.sum(x[res.data[:, 0] < 3.5] < 9.0):.2f} s before 3.5 s")
        for a, name in zip(ax[1:], ("zero", "singular")):
            # law 9 weighs J / h (its SR weight is the default's); GSR's N.m.s-scaled weight is not its own
            extra = [] if law != 9 else [("steering.alpha0", 0.01), ("steering.mu", 10.0)]
            res = replay(law, None, tmp / f"wie_{name}_{law}", f"scenarios/wie2001_roll_{name}.toml", stop=15.0,
                         overrides=extra)
            err = np.degrees(column(res.columns, res.data, "spacecraft.att_error"))
            a.semilogy(res.data[:, 0], np.maximum(err, 1e-6), style, label=LAWS[law])
            within = res.data[:, 0][np.flatnonzero(err > 1.0)[-1] + 1] if np.any(err > 1.0) else 0.0
            print(f"Wie 2001 {name} start, {LAWS[law]}: attitude error within 1 deg from {within:.2f} s; "
                  f"final {err[-1]:.2g} deg")
    ax[0].set(title="Valk et al. 2018: (10, 0, 0) N.m", xlabel="t, s", ylabel="x torque delivered, N.m")
    ax[1].set(title="Wie et al. 2001 roll from sigma = 0", xlabel="t, s", ylabel="attitude error, deg")
    ax[2].set(title="... from (90, 0, -90, 0) deg", xlabel="t, s")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    save_figure(fig, ROOT / "docs/figures/predictive_cases.png")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "out/benchmark_predictive_open_loop")
