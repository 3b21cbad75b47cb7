"""One run of a sweep and its row of runs.csv: co-simulate a run of the run list, then the outcome
columns (defined in :mod:`orchestrator.columns`) from its result.

The test behind the first singular point's class (along the singular direction u, not along h) and
the working gimbals' envelope after a failure are explained in :mod:`orchestrator.sweep`'s docstring,
under "Outcome of a run".
"""
from __future__ import annotations

import atexit
import os
import shutil
import tempfile
import threading
import time
from pathlib import Path

from .columns import OUTCOME_COLUMNS, switch_score_names


#: one co-simulation per process at a time (FMU instance names are unique per process only, and
#: pythonfmu instances must not run in parallel threads); matters in a multi-threaded Dask worker
_ONE_AT_A_TIME = threading.Lock()


def run_one(spec: dict, files: dict, stop=None, tmp_root=None) -> dict:
    """One run of a sweep: co-simulate in this process's folder of runs (its files replace the last
    run's there; the folder is removed at exit) and return its row.  The run's FMU instances are those
    the process's last run kept, reset (run_scenario's ``reuse_instances``), and are kept for its next.

    ``files``: {digest: path} of the files the spec names by digest (its scenario and the FMU of each
    instance; :mod:`orchestrator.content`).  ``tmp_root``: the folder to make the folder of runs in
    (the local pool's scratch folder, which the sweep removes at its end; else the system's).
    Never raises for a failing run: its outcome is ``failed: <message>``.  ``stop``: as for
    run_scenario, polled between steps; a stopped run raises run.Interrupted (not a finished run, no row).
    """
    with _ONE_AT_A_TIME:
        return _run_one(spec, files, stop, tmp_root)


#: {the folder asked for (None: the system's temporary one): the folder of this process's runs in it}
_folders: dict = {}


def _run_folder(tmp_root) -> str:
    """The folder this process's runs write in (each run's files replace the last's), made once in
    tmp_root (else the system's temporary folder) and removed at exit."""
    root = tmp_root if tmp_root and os.path.isdir(tmp_root) else None
    folder = _folders.get(root)
    if folder is None or not os.path.isdir(folder):
        folder = _folders[root] = tempfile.mkdtemp(prefix="cmgsim-run-", dir=root)
    return folder


@atexit.register
def _remove_run_folders():
    for folder in _folders.values():
        shutil.rmtree(folder, ignore_errors=True)


def _run_one(spec: dict, files: dict, stop, tmp_root) -> dict:
    from .run import Interrupted, run_scenario
    row = _blank_row(spec)
    t0 = time.perf_counter()
    fmus = {inst: str(files[h]) for inst, h in spec["fmus"].items()}
    tmp = _run_folder(tmp_root)
    try:
        # every instance is given its FMU file (the sweep's snapshot as it is: never rebuilt under the
        # runs), so no FMU is looked for in fmu_dir, the process's folder of runs; the run's files stay in
        # its unfinished/ folder until the next run empties it (publish_files=False)
        res = run_scenario(files[spec["scenario"]], spec["overrides"], out_dir=Path(tmp) / "run", step=spec["step"],
                           master=spec["master"], fmu_dir=tmp, fmus=fmus, figures=False, compare_reference=False,
                           stop_time=spec["stop_time"], inputs=spec["inputs"], stop=stop, rebuild=False,
                           rows_in_file=False, reuse_instances=True, publish_files=False)
        row.update(outcome(res.columns, res.data, res.summary, res.score, res.extent))
        if spec.get("switch_segments"):
            row.update(switching_outcome(res.columns, res.data, res.summary, res.score, spec["switch_segments"],
                                         res.extent))
        ideal = spec["values"].get("slew.ideal_settling_time")
        if ideal is not None and row["settling_time"] is not None:
            row["settling_delay"] = row["settling_time"] - ideal
    except Interrupted:          # stopped (a signal to the worker): not a finished run, no row
        raise
    except Exception as exc:     # a failed run is a row
        row = failed_row(spec, " ".join(str(exc).split()) or type(exc).__name__)
    row["wall_time_s"] = round(time.perf_counter() - t0, 4)
    return row


def _blank_row(spec: dict) -> dict:
    row = {"run_id": spec["run_id"], "draw": spec["draw"], "law": spec["law"], **spec["values"]}
    row.update({k: None for k in OUTCOME_COLUMNS})
    row.update({k: None for k in switch_score_names(spec["switch_segments"])} if spec.get("switch_segments") else {})
    return row


def failed_row(spec: dict, message: str) -> dict:
    """The row of a run that failed: its varied values and outcome ``failed: <message>`` (one line)."""
    row = _blank_row(spec)
    row["outcome"] = "failed: " + " ".join(message.split())
    return row


def outcome(columns: list[str], data: np.ndarray, summary: dict, score=None, extent=None) -> dict:
    """The outcome columns of a run from its result (defined in orchestrator.columns).

    ``score``: the run's cmgphysics.scoring.Score if it was computed already (RunResult.score);
    ``extent``: the envelope's distance along a ray (RunResult.extent), None: radial_extent.
    Where gimbals have failed (the CmgArray's ``failed`` inputs in the result), the envelope and
    the singular direction are those of the working gimbals, shifted by the momentum of the failed
    ones, which hold their angles.
    """
    import numpy as np
    from cmgphysics.scoring import classify_near_singular, settling_time, working
    from cmgphysics.envelope import radial_extent
    from cmgphysics.thresholds import TORQUE_LOST

    from .reference import roles
    from .results import column, envelope_array, score_run
    r = roles(summary["fmus"])
    extent = extent or radial_extent
    sc = score if score is not None else score_run(columns, data, summary["parameters"], summary["fmus"], extent)
    t = data[:, 0]
    h = column(columns, data, f"{r['cmg']}.h")
    array = envelope_array(summary["parameters"], r["cmg"], summary["fmus"][r["cmg"]])
    sigma = column(columns, data, f"{r['cmg']}.gimbal_angle")
    failed = column(columns, data, f"{r['cmg']}.failed")
    mask = (lambda i: None) if failed is None else (lambda i: failed[i])

    hn = np.linalg.norm(h, axis=1)
    counts = sc.counts()
    enc = sc.encounters
    out = {"outcome": "ok", "min_m": float(np.min(column(columns, data, f"{r['steering']}.m"))),
           "min_m_rel": sc.min_m_rel, "max_h": float(np.max(hn)),
           "n_encounters": len(enc), "n_internal": sum(e.internal for e in enc),
           **{f"n_{k}": n for k, n in counts.items()},
           "first_encounter_class": enc[0].kind if enc else None,
           "time_in_singular": float(sum(e.duration for e in enc)),
           "trapped": enc[-1].kind if enc and not enc[-1].escaped else None,
           "torque_err_rms": sc.torque_err_rms, "torque_err_peak": sc.torque_err_peak,
           "time_err_gt_10pct": sc.time_err_gt, "time_err_to_95": sc.time_err_gt_to_reach,
           "t_lost_for_good": sc.t_lost_for_good,
           "envelope_reached": sc.envelope_reached, "t_reach_95": sc.t_reach,
           "goal_met": None if sc.reach is None else int(sc.goal_met)}
    k = int(np.argmax(hn))
    if hn[k] > 1e-12:
        sub, _, h_failed = working(array, sigma[k], mask(k))
        out["max_h_frac"] = float(hn[k] / extent(sub, h[k], h_failed))
    missed = sc.torque_err > TORQUE_LOST
    out["time_err_gt_10pct_total"] = float(np.sum(np.diff(t)[missed[1:]]))
    if missed.any():
        out["t_first_err_gt_10pct"] = float(t[np.argmax(missed)])
    if sc.t_lost_for_good is not None:
        out["outcome"] = "stalled"
    i = sc.first_singular_index
    if i is not None:
        p = classify_near_singular(array, sigma[i], mask(i))
        out.update(t_first_singular=float(t[i]), h_at_first_singular=float(hn[i]), hu_at_first_singular=p.hu,
                   envelope_at_first_singular=p.envelope,
                   outcome="saturation" if p.kind == "saturation" else "internal_singularity")
    if "spacecraft" in r:
        att = column(columns, data, f"{r['spacecraft']}.att_error")
        out["final_att_error"] = float(att[-1])
        out["settling_time"] = settling_time(t, att)
    return out


#: the outcome columns of the constant request's goal, empty for a switching request (the SWITCH columns
#: score it: orchestrator.columns)
CONSTANT_GOAL_COLUMNS = ("envelope_reached", "t_reach_95", "time_err_to_95", "goal_met")


def switching_outcome(columns: list[str], data: np.ndarray, summary: dict, score, segments: int,
                      extent=None) -> dict:
    """The SWITCH columns of a run whose request is piecewise constant (orchestrator.columns;
    cmgphysics.scoring.switching_score), up to ``segments`` segments, and the constant request's goal
    columns emptied; ``extent`` as for :func:`outcome`."""
    from cmgphysics.envelope import radial_extent
    from cmgphysics.scoring import switching_score

    from .reference import roles
    from .results import column, envelope_array, score_run
    r = roles(summary["fmus"])
    extent = extent or radial_extent
    sc = score if score is not None else score_run(columns, data, summary["parameters"], summary["fmus"], extent)
    cmg = r["cmg"]
    sw = switching_score(sc, data[:, 0], column(columns, data, f"{cmg}.gimbal_angle"),
                         column(columns, data, f"{r['steering']}.torque_cmd"), column(columns, data, f"{cmg}.h"),
                         envelope_array(summary["parameters"], cmg, summary["fmus"][cmg]),
                         column(columns, data, f"{cmg}.failed"), extent)
    if len(sw.segments) > segments:
        raise ValueError(f"the request has {len(sw.segments)} constant segments, more than the {segments} drawn")
    out = {k: None for k in (*CONSTANT_GOAL_COLUMNS, *switch_score_names(segments))}
    for k, seg in enumerate(sw.segments, 1):
        out.update({f"switch_err_time[{k}]": seg.err_time, f"switch_reach[{k}]": seg.reach,
                    f"switch_reach_ideal[{k}]": seg.ideal})
    out.update(switch_err_time_total=sw.err_time_total, switch_err_time_worst=sw.err_time_worst,
               switch_reach_last=sw.reach_last, switch_shortfall=sw.shortfall, switch_goal_met=int(sw.goal_met))
    return out
