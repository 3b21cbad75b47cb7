"""`cmgsim reference`: the monolithic reference of a scenario, written like a run.

The scenario is resolved against its FMUs' model descriptions as for `cmgsim run` (orchestrator.wiring,
no FMU loaded); its parameters are applied to the slave classes in-process and the physics core
integrates the whole system in one ODE (orchestrator.reference, cmgphysics.simulate).  The result goes
to result.csv and summary.json in the format of `cmgsim run` (the same columns where the reference has
the quantity, the same summary from the same rows), plus the same figure, so that a run and its
reference can be compared file against file (`cmgsim compare`).
"""
from __future__ import annotations

import re
import time
from pathlib import Path

import numpy as np

from .build import ensure_fmus
from .master import communication_points
from .plots import FigureFormat, scenario_figures
from .reference import given_parameters, reference_run, reference_step, roles
from .run import RunResult, default_out_dir, publish, run_extent, start_folder, summarize, write_summary
from .scenario import ScenarioError, prepare_scenario
from .wiring import Wiring, builtin_models

#: the thesis's open-loop cases by their short names
SHORT_NAMES = {"sim1": "sim1_constant_torque.toml", "sim2": "sim2_switching_torque.toml"}
SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"

#: result.csv columns the reference has, by (model role, variable): the Trajectory history of each.
#: The reference's gimbals follow the law continuously (ideal tracking), so their rate at a row is the
#: law's output there; failures are not part of it (reference_run refuses them): `failed` is 0.
QUANTITIES = {
    ("cmg", "gimbal_rate_cmd"): lambda tr: tr.sigma_dot,
    ("cmg", "failed"): lambda tr: np.zeros_like(tr.sigma),
    ("cmg", "gimbal_angle"): lambda tr: tr.sigma,
    ("cmg", "gimbal_rate"): lambda tr: tr.sigma_dot,
    ("cmg", "h"): lambda tr: tr.h,
    ("cmg", "torque"): lambda tr: tr.torque_out,
    ("steering", "torque_cmd"): lambda tr: tr.torque_cmd,
    ("steering", "gimbal_angle"): lambda tr: tr.sigma,
    ("steering", "failed"): lambda tr: np.zeros_like(tr.sigma),
    ("steering", "gimbal_rate_cmd"): lambda tr: tr.sigma_dot,
    ("steering", "m"): lambda tr: tr.m,
    ("steering", "det_Je"): lambda tr: tr.det_je,
    ("steering", "torque_out"): lambda tr: tr.torque_out,
    ("spacecraft", "h_cmg"): lambda tr: tr.h,
    ("spacecraft", "torque_cmg"): lambda tr: tr.torque_out,
    ("spacecraft", "q"): lambda tr: tr.extra["q"],
    ("spacecraft", "omega"): lambda tr: tr.extra["omega"],
    ("spacecraft", "torque_cmd"): lambda tr: tr.torque_cmd,
    ("spacecraft", "V"): lambda tr: tr.extra["V"],
    ("spacecraft", "att_error"): lambda tr: tr.extra["att_error"],
}


def scenario_path(name) -> Path:
    """A scenario file, or one of SHORT_NAMES (sim1, sim2) for the thesis's scenario of that case."""
    return SCENARIOS / SHORT_NAMES[name] if str(name) in SHORT_NAMES else Path(name)


def reference_rows(wiring: Wiring, traj) -> tuple[list[str], np.ndarray]:
    """(columns, rows) of result.csv from the reference trajectory: time, then per instance its inputs
    and outputs in modelDescription order, those the reference has (QUANTITIES)."""
    role_of = {inst: role for role, inst in roles(wiring.models).items()}
    cols, blocks = ["time"], [traj.t[:, None]]
    for inst in wiring.instances.values():
        role = role_of.get(inst.name)
        for n in inst.names("input") + inst.names("output"):
            base = n.split("[")[0]
            get = QUANTITIES.get((role, base))
            if get is None:
                continue
            values = np.asarray(get(traj), dtype=float)
            values = values.reshape(len(traj.t), -1)
            k = inst.expand(base).index(n)
            cols.append(f"{inst.name}.{n}")
            blocks.append(values[:, k:k + 1])
    return cols, np.hstack(blocks)


def reference_scenario(path, overrides=(), out_dir=None, fmu_dir="build/fmus", step=None, stop_time=None,
                       dt: float | None = None, figures=True, rebuild: bool = True) -> RunResult:
    """The monolithic reference of a scenario file, written to out_dir (default: the run's default folder
    with _reference, orchestrator.run.default_out_dir):
    result.csv, summary.json and the figure, as `cmgsim run` writes them.

    ``overrides``, ``step``, ``stop_time``, ``fmu_dir``, ``rebuild``: as for orchestrator.run.run_scenario;
    ``dt``: the RK4 step, dividing the communication step (default: orchestrator.reference.reference_step);
    ``figures``: False, True or a FigureFormat as a dict.  ScenarioError for a mistake in the scenario
    or the overrides, or a scenario that has no monolithic reference (naming why).  Like a run, it
    writes in out_dir/unfinished/ and then replaces what the last run wrote in out_dir, leaving other
    files there.
    """
    scen = prepare_scenario(path, step, None, stop_time)
    fmu_dir = ensure_fmus(Path(fmu_dir), builtin_models(scen, overrides)) if rebuild else Path(fmu_dir)
    wiring = Wiring(scen, fmu_dir, list(overrides))
    try:
        wiring.applied = given_parameters(wiring)
        dt = reference_step(scen.step, dt, "spacecraft" in roles(wiring.models))
    except ValueError as exc:       # naming the parameter at fault: blame its --set if it was one
        at = next((f"--set {key}" for key, _ in overrides if re.match(rf"{re.escape(key)}(\[[0-9,]+\])? = ", str(exc))),
                  scen.path)
        raise ScenarioError(f"{at}: {exc}") from None
    out = (Path(out_dir) if out_dir is not None
           else default_out_dir(path, wiring.applied, wiring.models, overrides, "_reference"))
    t_wall = time.perf_counter()
    traj, why = reference_run(wiring, dt)
    if traj is None:
        raise ScenarioError(f"{scen.path}: no monolithic reference: {why}")
    points = communication_points(scen.start_time, scen.stop_time, scen.step)
    if len(points) != len(traj.t) or not np.allclose(points, traj.t, rtol=0, atol=1e-9 * scen.step):
        raise RuntimeError(f"the reference was recorded at {len(traj.t)} points, not at the {len(points)} "
                           "communication points")
    traj.t = points         # the run's times, exactly
    cols, data = reference_rows(wiring, traj)
    extent = run_extent(wiring)
    summary, score = summarize(wiring, cols, data, time.perf_counter() - t_wall, extent)
    summary.update(master="monolithic", reference_dt=dt, failed=None)
    work = start_folder(out)
    (work / "result.csv").write_text(",".join(cols) + "\n" + "".join(",".join(map(repr, row)) + "\n"
                                                                      for row in data.tolist()))
    result = RunResult(summary, cols, data, work, score, extent)
    if figures:
        summary["figures"] = [str(out / p.name) for p in scenario_figures(
            result, Path(path).stem, list(overrides), FigureFormat.of(figures),
            how=f"monolithic reference, RK4 at {dt:g} s, recorded every {scen.step:g} s")]
    write_summary(work, summary)
    result.out_dir, result.replaced = out, publish(work, out)
    return result


def compare_results(dir_a, dir_b) -> list[tuple[str, float, float]]:
    """[(column, max |a - b|, time of that maximum)] over the columns two result.csv files share, rows
    matched by time; ScenarioError if a file is missing or their times differ."""
    tables = []
    for d in (Path(dir_a), Path(dir_b)):
        f = d / "result.csv"
        if not f.is_file():
            raise ScenarioError(f"{d}: no result.csv")
        with open(f) as fh:
            header = fh.readline().strip().split(",")
        tables.append((header, np.loadtxt(f, delimiter=",", skiprows=1, ndmin=2)))
    (ca, a), (cb, b) = tables
    if a.shape[0] != b.shape[0] or not np.allclose(a[:, 0], b[:, 0], rtol=0, atol=1e-9):
        raise ScenarioError(f"{dir_a} and {dir_b}: their rows are at different times ({a.shape[0]} and "
                            f"{b.shape[0]} rows); give both the same --step and --stop")
    out = []
    for name in ca[1:]:
        if name in cb:
            d = np.abs(a[:, ca.index(name)] - b[:, cb.index(name)])
            k = int(np.nanargmax(d)) if np.any(np.isfinite(d)) else 0
            out.append((name, float(d[k]), float(a[k, 0])))
    return out
