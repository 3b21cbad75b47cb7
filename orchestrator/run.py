"""Run a scenario: co-simulate, write result.csv, summary.json and the figures."""
from __future__ import annotations

import csv
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .master import CoSimulation, SimulationError, communication_points
from .scenario import check_experiment, load_scenario

#: m below which the array counts as singular in the summary
SINGULAR_M = 0.05
#: attitude error at the stop time below which a maneuver counts as completed, rad (0.057 deg)
COMPLETED_ATT_ERROR = 1e-3


@dataclass
class RunResult:
    summary: dict
    columns: list[str]
    data: np.ndarray
    out_dir: Path


def ensure_fmus(fmu_dir: Path) -> Path:
    """Build the FMUs into fmu_dir if any is missing or older than the sources."""
    from .build import FMUS, ROOT, build_fmus
    fmu_dir = Path(fmu_dir)
    sources = list((ROOT / "cmgphysics").glob("*.py")) + list((ROOT / "fmus").rglob("*.py"))
    newest = max(p.stat().st_mtime for p in sources)
    paths = [fmu_dir / f"{s.model}.fmu" for s in FMUS]
    if not all(p.is_file() and p.stat().st_mtime >= newest for p in paths):
        build_fmus(fmu_dir)
    return fmu_dir


class Progress:
    """A one-line progress bar on a terminal; silent otherwise."""

    def __init__(self, total: int, enabled: bool | None = None):
        self.total = total
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.last = -1

    def update(self, k: int):
        if not self.enabled:
            return
        pct = int(100 * k / max(self.total, 1))
        if pct != self.last:
            self.last = pct
            bar = "#" * (pct // 4)
            sys.stderr.write(f"\r[{bar:<25}] {pct:3d}%")
            sys.stderr.flush()

    def close(self):
        if self.enabled:
            sys.stderr.write("\n")


def run_scenario(path, overrides=(), out_dir=None, step=None, master=None, fmu_dir="build/fmus",
                 progress=None, figures=True, compare_reference=True, stop_time=None,
                 inputs: dict | None = None) -> RunResult:
    """Co-simulate a scenario file; see `cmgsim run --help`.

    ``overrides``: (instance.variable, value) parameter settings on top of the scenario's;
    ``inputs``: {instance.input: value or table} replacing or adding scenario [inputs] entries.

    Raises ScenarioError for a mistake in the scenario or the overrides (before
    anything is simulated) and SimulationError if an FMU fails mid-run (result.csv
    then holds what was computed so far).
    """
    scen = load_scenario(path)
    if step is not None:
        scen.step = float(step)
    if master is not None:
        scen.master = master
    if stop_time is not None:
        scen.stop_time = float(stop_time)
    if inputs:
        scen.inputs.update(inputs)
    check_experiment(scen)
    out = Path(out_dir) if out_dir is not None else Path("out") / Path(path).stem
    sim = CoSimulation(scen, ensure_fmus(Path(fmu_dir)), list(overrides))
    out.mkdir(parents=True, exist_ok=True)
    points = communication_points(scen.start_time, scen.stop_time, scen.step)
    bar = Progress(len(points) - 1, progress)
    rows = []
    t_wall = time.perf_counter()
    failure = None
    with open(out / "result.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(sim.columns)
        try:
            sim.setup()
            rows.append(sim.row())
            writer.writerow(_fmt(rows[-1]))
            for k in range(1, len(points)):
                sim.step(points[k] - points[k - 1])
                sim.t = points[k]
                rows.append(sim.row())
                writer.writerow(_fmt(rows[-1]))
                bar.update(k)
        except SimulationError as exc:
            failure = exc
        finally:
            fh.flush()
            bar.close()
            sim.close()
    wall = time.perf_counter() - t_wall
    data = np.array(rows) if rows else np.empty((0, len(sim.columns)))
    summary = summarize(sim, data, wall)
    summary["failed"] = str(failure) if failure else None
    if failure is None and compare_reference:
        summary["reference"] = _reference_summary(sim, data)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    result = RunResult(summary, sim.columns, data, out)
    if figures and len(data) > 1:
        from .plots import scenario_figures
        summary["figures"] = [str(p) for p in scenario_figures(result, Path(path).stem)]
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if failure is not None:
        raise failure
    return result


def _fmt(row):
    return [repr(float(x)) for x in row]


def column(columns: list[str], data: np.ndarray, name: str) -> np.ndarray | None:
    """One column of the result by name, or a stacked vector for a base name (``cmg.h``)."""
    if name in columns:
        return data[:, columns.index(name)]
    idx = [i for i, c in enumerate(columns) if c.startswith(name + "[")]
    return data[:, idx] if idx else None


def summarize(sim: CoSimulation, data: np.ndarray, wall: float) -> dict:
    from .reference import roles
    r = roles(sim.models)
    cols = sim.columns
    t = data[:, 0] if len(data) else np.array([])
    s = {"scenario": str(sim.scen.path), "stop_time": float(t[-1]) if len(t) else None,
         "steps": max(len(t) - 1, 0), "wall_time_s": round(wall, 4), "master": sim.scen.master,
         "step": sim.scen.step, "min_m": None, "min_m_time": None, "first_singular_time": None,
         "first_singular_h": None, "final_att_error": None, "momentum_drift": None}
    m = column(cols, data, f"{r['steering']}.m") if "steering" in r and len(t) else None
    h = column(cols, data, f"{r['cmg']}.h") if "cmg" in r and len(t) else None
    if m is not None:
        i = int(np.argmin(m))
        s["min_m"], s["min_m_time"] = float(m[i]), float(t[i])
        sing = np.flatnonzero(m < SINGULAR_M)
        if sing.size:
            s["first_singular_time"] = float(t[sing[0]])
            if h is not None:
                s["first_singular_h"] = float(np.linalg.norm(h[sing[0]]))
    if h is not None:
        s["max_h"] = float(np.max(np.linalg.norm(h, axis=1)))
    failed = column(cols, data, f"{r['cmg']}.failed") if "cmg" in r and len(t) else None
    s["failures"] = [] if failed is None else [
        {"gimbal": i + 1, "time": float(t[np.argmax(failed[:, i] > 0.5)])}
        for i in range(failed.shape[1]) if np.any(failed[:, i] > 0.5)]
    if "spacecraft" in r and len(t):
        sc = r["spacecraft"]
        s["final_att_error"] = float(column(cols, data, f"{sc}.att_error")[-1])
        I = np.array([[sim.applied[f"{sc}.I[{i},{j}]"] for j in (1, 2, 3)] for i in (1, 2, 3)])
        w = column(cols, data, f"{sc}.omega")
        hc = column(cols, data, f"{sc}.h_cmg")
        H = np.linalg.norm(w @ I.T + hc, axis=1)
        s["momentum_drift"] = float(np.max(np.abs(H - H[0])))
        s["completed"] = bool(s["final_att_error"] < COMPLETED_ATT_ERROR)
        if not s["completed"]:
            why = f"attitude error {s['final_att_error']:.3g} rad at t = {t[-1]:g} s"
            if s["first_singular_time"] is not None:
                why += (f"; the array met a singular configuration at t = {s['first_singular_time']:g} s "
                        f"(|h| = {s['first_singular_h']:.3f} N.m.s) and could not deliver the request")
            s["why_not_completed"] = why
    s["fmus"] = sim.models
    s["parameters"] = sim.applied
    return s


def _reference_summary(sim: CoSimulation, data: np.ndarray) -> dict:
    from .reference import compare, reference_run, roles
    traj, why = reference_run(sim)
    if traj is None:
        return {"available": False, "why": why}
    r = roles(sim.models)
    sigma = column(sim.columns, data, f"{r['cmg']}.gimbal_angle")
    q = column(sim.columns, data, f"{r['spacecraft']}.q") if "spacecraft" in r else None
    err = compare(traj, data[:, 0], sigma, q)
    return {"available": True, **err}
