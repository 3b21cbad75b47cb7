"""Run a scenario: co-simulate, write result.csv, summary.json and the figures."""
from __future__ import annotations

import contextlib
import json
import operator
import os
import shutil
import struct
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .build import FMUS, ensure_fmus, missing_and_stale
from .master import CoSimulation, SimulationError, communication_points
from .recorder import Recorder
from .results import column, envelope_distance, momentum_balance, saturation, score_run
from .scenario import ScenarioError, prepare_scenario
from .wiring import builtin_models

#: attitude error at the stop time below which a maneuver counts as completed, rad (0.057 deg)
COMPLETED_ATT_ERROR = 1e-3


@dataclass
class RunResult:
    summary: dict
    columns: list[str]
    data: np.ndarray
    out_dir: Path
    score: object = None        #: cmgphysics.scoring.Score of the run (None without a CmgArray and SteeringLaw)
    extent: object = None       #: the envelope's distance along a ray its scores took (results.envelope_distance)
    replaced: bool = False      #: whether out_dir held an earlier finished run, which this one replaced


def run_scenario(path, overrides=(), out_dir=None, step=None, master=None, fmu_dir="build/fmus",
                 progress=None, figures=True, compare_reference=True, stop_time=None,
                 inputs: dict | None = None, checkpoint_every: float | None = None,
                 rebuild: bool = True, stop=None, output_interval: float | None = None,
                 variables: list[str] | None = None, fmus: dict[str, str] | None = None,
                 rows_in_file: bool = True, warn=None, reuse_instances: bool = False,
                 publish_files: bool = True) -> RunResult:
    """Co-simulate a scenario file; see `cmgsim run --help`.

    ``overrides``: (instance.variable, value) settings on top of the scenario's: a parameter's value,
    or an unconnected input's constant value (as in [inputs]);
    ``inputs``: {instance.input: value or table} replacing or adding scenario [inputs] entries;
    ``figures``: False for none, True or an orchestrator.plots.FigureFormat as a dict for its format;
    ``output_interval``, ``variables``: what result.csv holds, replacing the scenario's [output]
    interval and variables (None keeps them); the summary and figures read every step of everything;
    ``checkpoint_every``: simulated seconds between checkpoints (out_dir/checkpoint.json);
    ``rebuild``: False uses the FMUs in fmu_dir as they are (no check against the sources, no build;
    a missing one is a ScenarioError naming it);
    ``fmus``: {instance: absolute .fmu path} replacing the scenario's [fmus] entries;
    ``rows_in_file``: False writes only the first and last rows to result.csv (a sweep's run, whose rows
    are read from the RunResult and whose folder is removed: formatting the others is wasted);
    ``reuse_instances``: set up on the FMU instances an earlier run of this process kept, reset by
    fmi2Reset (a fresh instance's state), and keep them for the next (CoSimulation's ``reuse``: a sweep's
    runs in one worker);
    ``publish_files``: False leaves a finished run's files in out_dir/unfinished/ (RunResult.out_dir),
    for a caller that reads only the RunResult and runs again in the same folder (a sweep's worker):
    no folder is then made or removed per run.

    Reports and stops through callbacks (the caller presents and decides; the run installs no signal
    handler):

    ``progress(stage, done, total)``: ``("building", 0, 1)`` before FMUs are built into fmu_dir (missing
    or older than their sources), ``("steps", k, n)`` after step k of the n steps (a resumed run
    starts counting at its checkpoint), then ``("finishing", 0, 1)`` once the steps are over (all done,
    or an FMU failed): the summary, the monolithic reference and the figure follow;
    ``warn(text)``: once the FMUs are set up, before the first step, for each thing the run does
    though it is likely a mistake (orchestrator.wiring.Wiring.warnings, also in summary.json's
    "warnings"), such as a steering law that models another array than it steers;
    ``stop()``: polled before every step; a reason (such as "signal 15") stops the run there, after a
    checkpoint if the run has them, with Interrupted;
    a KeyboardInterrupt after "finishing" (Ctrl-C, or a signal handler of the caller's raising it) still
    writes the summary of the whole run, without what was not done, and raises Interrupted.

    The run writes in out_dir/unfinished/ (UNFINISHED) and moves its files into out_dir once its steps
    are all done, replacing the earlier run's there (RunResult.replaced says whether there was one); a
    run that fails or is stopped before that leaves out_dir as it was and what it computed in
    out_dir/unfinished/ (the ``folder`` of the exception).  ``out_dir`` defaults to out/ and the name of
    the run's figure (:func:`default_out_dir`), so runs with other settings sit side by side.

    Raises ScenarioError for a mistake in the scenario or the overrides (before
    anything is simulated), SimulationError if an FMU fails mid-run and
    Interrupted when stopped.
    """
    if checkpoint_every is not None and not checkpoint_every > 0:
        raise ScenarioError(f"--checkpoint-every {checkpoint_every!r} must be positive (simulated seconds)")
    scen = prepare_scenario(path, step, master, stop_time, inputs, output_interval, variables, fmus)
    if rebuild:
        models = builtin_models(scen, overrides)
        if progress and not Path(fmu_dir).is_file() and any(
                missing_and_stale(fmu_dir, [spec.model for spec in FMUS] + list(models))):
            progress("building", 0, 1)      # (a file is refused by ensure_fmus, naming it)
        fmu_dir = ensure_fmus(Path(fmu_dir), models)
    sim = CoSimulation(scen, Path(fmu_dir), list(overrides), reuse=reuse_instances)
    plan = {"scenario": str(Path(path).resolve()), "overrides": list(overrides), "step": scen.step,
            "master": scen.master, "stop_time": scen.stop_time, "inputs": inputs or {},
            "fmu_dir": str(Path(fmu_dir).resolve()), "fmus": dict(fmus or {}), "checkpoint_every": checkpoint_every,
            "figures": figures, "compare_reference": compare_reference,
            "output_interval": output_interval, "variables": variables, "rows_in_file": rows_in_file,
            "publish_files": publish_files}
    return _execute(sim, None if out_dir is None else Path(out_dir), plan, progress, stop, warn, resume=None)


def default_out_dir(path, parameters: dict, models: dict, overrides=(), suffix: str = "") -> Path:
    """out/ and the name of the run's figure (orchestrator.plots.figure_stem: the scenario, the law, every
    other --set), then ``suffix``."""
    from .plots import figure_stem
    return Path("out") / (figure_stem(Path(path).stem, parameters, models, overrides) + suffix)


def resume_run(out_dir, progress=None, stop=None, warn=None) -> RunResult:
    """Continue an interrupted `cmgsim run --checkpoint-every` from its last checkpoint.

    result.csv is cut back to the rows of the checkpoint and appended to; the rows equal an
    uninterrupted run's bit for bit.  ``progress``, ``stop`` and ``warn``: as for run_scenario.
    """
    out = Path(out_dir)
    if out.name == UNFINISHED:
        out = out.parent
    work = out / UNFINISHED
    ck_path = work / CHECKPOINT
    if not ck_path.is_file():
        finished = " holds a finished run and" if (out / "summary.json").is_file() else ""
        raise ScenarioError(f"{out}{finished} has no stopped run to resume (no {UNFINISHED}/{CHECKPOINT}: "
                            f"only a run started with --checkpoint-every can be resumed)")
    try:
        ck = json.loads(ck_path.read_text())
        plan = ck["plan"]
    except (json.JSONDecodeError, KeyError) as exc:
        raise ScenarioError(f"{ck_path}: not a cmgsim checkpoint ({exc})") from None
    scen = prepare_scenario(plan["scenario"], plan["step"], plan["master"], plan["stop_time"], plan["inputs"],
                            plan.get("output_interval"), plan.get("variables"), plan.get("fmus"))
    sim = CoSimulation(scen, Path(plan["fmu_dir"]), [tuple(o) for o in plan["overrides"]])
    if not (work / "result.csv").is_file():
        raise ScenarioError(f"{work}: result.csv is missing; the checkpoint cannot be resumed")
    if ck.get("format", 1) >= 2 and not (work / CHECKPOINT_ROWS).is_file():
        raise ScenarioError(f"{work}: {CHECKPOINT_ROWS} (every row of the run) is missing; the checkpoint "
                            f"cannot be resumed")
    return _execute(sim, out, plan, progress, stop, warn, resume=ck)


class Interrupted(RuntimeError):
    """The run was stopped (its ``stop`` callback, or a KeyboardInterrupt after the steps); a
    checkpoint was written if the run had them.  ``folder``: where what it computed is."""

    def __init__(self, message: str, folder: Path | None = None):
        super().__init__(message)
        self.folder = folder


#: the subfolder of a run's output folder it writes in until its steps are done
UNFINISHED = "unfinished"
CHECKPOINT = "checkpoint.json"
#: a checkpointed run's every row of every column, float64 in the order of Recorder.columns: what the
#: summary and figures of a resumed run read of the steps before its checkpoint (result.csv may hold less)
CHECKPOINT_ROWS = "checkpoint_rows.f64"


def _line(values) -> bytes:
    return (",".join(values) + "\n").encode()


def start_folder(out: Path) -> Path:
    """The folder a new run in out writes in until it is done (out/UNFINISHED), made empty: an earlier
    unfinished run's files there go (the folder itself stays: removing a folder can cost milliseconds
    on a disk mounted with online discard, and a sweep's worker starts thousands of runs in one)."""
    work = out / UNFINISHED
    if work.is_dir() and not work.is_symlink():
        for p in work.iterdir():
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)
    else:
        work.unlink(missing_ok=True)
        work.mkdir(parents=True)
    return work


def publish(work: Path, out: Path) -> bool:
    """Move a run's files from work into out, replacing those of the run out held (clear_run_files),
    summary.json last; a checkpoint is dropped (the run is done).  Whether out held a finished run."""
    replaced = (out / "summary.json").is_file()
    clear_run_files(out)
    for name in (CHECKPOINT, CHECKPOINT + ".tmp", CHECKPOINT_ROWS):
        (work / name).unlink(missing_ok=True)
    for p in sorted(work.iterdir(), key=lambda p: p.name == "summary.json"):
        os.replace(p, out / p.name)
    work.rmdir()
    return replaced


def clear_run_files(out: Path):
    """What an earlier run (or reference) wrote in out goes, its summary.json (the mark of a finished
    run) before the rest, so the folder never holds one run's result beside another's summary or
    figure; files that are not a run's stay."""
    out.mkdir(parents=True, exist_ok=True)
    try:
        figures = json.loads((out / "summary.json").read_text()).get("figures", [])
    except (OSError, ValueError, AttributeError):
        figures = []
    for name in ["summary.json", *(Path(f).name for f in figures), CHECKPOINT, CHECKPOINT + ".tmp",
                 CHECKPOINT_ROWS]:
        (out / name).unlink(missing_ok=True)


class _Rows:
    """result.csv rows, written whole lines at a time (a killed run never leaves half a row).

    Rows are passed to the file in batches of ROWS_PER_WRITE, one write call each (their text made in one
    call, recorder.RowText), and at every checkpoint and at the end, so a kill loses at most the rows of
    one batch.  Every row is kept as its values' doubles (Recorder.values, packed by a struct: a
    third of what numpy's conversion of the rows' tuples cost, and no tuple of the columns made for the
    rows result.csv does not hold); ``data`` makes the array of the columns, and a checkpointed run
    appends the rows' columns to ``binary`` (CHECKPOINT_ROWS, little-endian float64).
    """

    ROWS_PER_WRITE = 50

    def __init__(self, fh, rec: Recorder, binary=None):
        self.fh, self.text, self.row_of, self.distinct, self.width = fh, rec.text, rec.row_of, rec.distinct, rec.width
        self._pack = struct.Struct(f"<{rec.width}d").pack
        self.packed = []                # every row's values, as bytes, appended as it is added
        self.pending = []               # the rows (their columns) result.csv is still to get
        self.last = None                # the last row added, its values
        self.binary, self.in_binary = binary, 0      # how many of the rows binary holds
        self.written = True             # whether the last row added is in result.csv

    def add(self, values, write: bool = True):
        """One row, its values (Recorder.values); ``write``: whether result.csv holds it."""
        self.packed.append(self._pack(*values))
        self.last, self.written = values, write
        if write:
            self.pending.append(self.row_of(values))
            if len(self.pending) >= self.ROWS_PER_WRITE:
                self.flush()
        if self.binary is not None and len(self.packed) - self.in_binary >= self.ROWS_PER_WRITE:
            self.flush()

    def write_last(self):
        """result.csv is to end with the last row added (a run that failed)."""
        if not self.written:
            self.pending.append(self.row_of(self.last))
            self.written = True

    def extend(self, rows):
        """Rows computed before, as their columns (a resumed run's), which result.csv and binary hold already."""
        holder = {}                     # a column of each value
        for column, k in enumerate(self.distinct):
            holder.setdefault(k, column)
        pick = operator.itemgetter(*(holder[k] for k in range(self.width)))
        self.packed.extend(self._pack(*pick(row)) for row in rows)
        self.in_binary = len(self.packed)

    def flush(self):
        if self.pending:
            self.fh.write(self.text.lines(self.pending))
            self.pending = []
        if self.binary is not None and self.in_binary < len(self.packed):
            self.binary.write(self._columns(self.packed[self.in_binary:]).astype("<f8", copy=False).tobytes())
            self.in_binary = len(self.packed)

    def tell(self) -> int:
        self.flush()
        return self.fh.tell()

    def _columns(self, packed: list) -> np.ndarray:
        values = np.frombuffer(b"".join(packed), dtype="<f8").reshape(len(packed), self.width)
        return values[:, self.distinct]

    def data(self) -> np.ndarray:
        """Every row, its columns (rows x Recorder.columns, float64)."""
        return self._columns(self.packed)


def _write_checkpoint(out: Path, plan: dict, sim: CoSimulation, k: int, csv_bytes: int, wall: float):
    ck = {"format": 2, "plan": plan, "index": k, "csv_bytes": csv_bytes, "wall_time_s": wall,
          "master_state": sim.get_state()}
    tmp = out / (CHECKPOINT + ".tmp")
    with open(tmp, "w") as fh:
        json.dump(ck, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, out / CHECKPOINT)


def _execute(sim: CoSimulation, out: Path | None, plan: dict, progress, stop, warn, resume: dict | None) -> RunResult:
    """The run of ``plan`` in ``out`` (None: default_out_dir, once the set-up says which law runs)."""
    scen = sim.scen
    # as floats: numpy scalars cost more per step, for the same doubles
    points = communication_points(scen.start_time, scen.stop_time, scen.step).tolist()
    every = plan.get("checkpoint_every")
    progress = progress or (lambda stage, done, total: None)
    warn = warn or (lambda text: None)
    stop = stop or (lambda: None)
    failure = None
    t_wall = time.perf_counter() - (resume["wall_time_s"] if resume else 0.0)
    rows = None          # the rows of the result (_Rows: what summarize and the figures read)
    set_up = False
    rec = Recorder(sim)
    if not plan.get("rows_in_file", True):
        rec.every = len(points)        # the first and the last row (Recorder.writes)
    try:
        sim.setup()       # a refused or failed set-up touches nothing in out
        set_up = True
        if out is None:
            out = default_out_dir(plan["scenario"], sim.applied, sim.models, plan["overrides"])
        work = out / UNFINISHED
        for text in sim.warnings:
            warn(text)
        if resume is None:
            start_folder(out).joinpath("result.csv").write_bytes(_line(rec.header))
        last = len(points) - 1
        values, writes = rec.values, rec.writes
        with open(work / "result.csv", "r+b", buffering=0) as fh, \
                _binary_rows(work, every, resume, len(rec.columns)) as (binary, before):
            rows = _Rows(fh, rec, binary)
            try:
                if resume is None:
                    fh.seek(0, os.SEEK_END)
                    rows.add(values())
                    k0 = 0
                else:
                    sim.set_state(resume["master_state"])
                    k0 = resume["index"]
                    fh.truncate(resume["csv_bytes"])
                    fh.seek(0, os.SEEK_END)
                    # the rows before the checkpoint
                    rows.extend(_read_rows(work / "result.csv") if before is None else before)
                next_ck = (points[k0] + every) if every else None
                add = rows.add
                for k in range(k0 + 1, last + 1):
                    why = stop()
                    if why:
                        if every:
                            _write_checkpoint(work, plan, sim, k - 1, rows.tell(), time.perf_counter() - t_wall)
                        raise Interrupted(_stopped_text(why, points[k - 1], out, every), work)
                    try:
                        sim.step(points[k] - points[k - 1])
                    except SimulationError:
                        rows.write_last()        # result.csv ends with the last point computed
                        raise
                    sim.t = points[k]
                    add(values(), writes(k, last))
                    progress("steps", k, last)
                    if every and points[k] >= next_ck - 1e-9 * scen.step:
                        _write_checkpoint(work, plan, sim, k, rows.tell(), time.perf_counter() - t_wall)
                        next_ck += every
            finally:
                rows.flush()       # what was computed so far, also when an FMU failed or the run was stopped
    except SimulationError as exc:
        failure = exc
    finally:
        sim.close()
    if not set_up:
        raise failure
    wall = time.perf_counter() - t_wall
    data = rows.data() if rows is not None and rows.packed else np.empty((0, len(rec.columns)))
    extent = run_extent(sim)
    summary, score = summarize(sim, rec.columns, data, wall, extent)
    summary["failed"] = str(failure) if failure else None
    # the figures are drawn in work and named where they will be
    result = RunResult(summary, rec.columns, data, work, score, extent)
    missing = "the comparison with the monolithic reference and the figure"
    # a KeyboardInterrupt from here on: the summary of the whole run, without what was not done yet
    progress("finishing", 0, 1)
    try:
        if failure is None and plan.get("compare_reference", True):
            # what the summary says if the reference is interrupted
            summary["reference"] = {"available": False, "why": "interrupted before it was computed"}
            summary["reference"] = _reference_summary(sim, rec.columns, data)
        missing = "the figure"
        if plan.get("figures", True) and len(data) > 1:
            from .plots import FigureFormat, scenario_figures
            summary["figures"] = [str((work if failure else out) / p.name) for p in scenario_figures(
                result, Path(plan["scenario"]).stem, plan["overrides"], FigureFormat.of(plan["figures"]))]
    except KeyboardInterrupt:
        summary.pop("figures", None)
        if failure is None:          # the steps are all done: the run is whole, but for what is missing
            write_summary(work, summary)
            publish(work, out)
            raise Interrupted(f"interrupted after the run: {out}/result.csv and summary.json hold all of it, "
                              f"without {missing}", out) from None
    write_summary(work, summary)
    if failure is not None:
        failure.folder = work
        raise failure
    if plan.get("publish_files", True):
        result.out_dir, result.replaced = out, publish(work, out)
    return result


def _stopped_text(why: str, t: float, out: Path, every) -> str:
    """What a run stopped at time t says: where its steps are, what became of out, how to go on."""
    text = f"interrupted by {why} at t = {t:g} s; the steps so far are in {out / UNFINISHED}/"
    if (out / "summary.json").is_file():
        text += f" ({out} still holds the last finished run)"
    if every:
        return text + f"; continue with `cmgsim resume {out}`"
    return text + "; a run started with --checkpoint-every T can be resumed from where it stopped"


@contextlib.contextmanager
def _binary_rows(out: Path, every, resume: dict | None, n_columns: int):
    """(the open CHECKPOINT_ROWS file of a checkpointed run, or None; for a resumed run, the rows
    before its checkpoint read from it, or None for a checkpoint of format 1, whose result.csv holds
    them all).  A resumed file is cut back to the checkpoint's rows, as result.csv is."""
    if not every:
        yield None, None
        return
    path = out / CHECKPOINT_ROWS
    before = None
    if resume is not None and resume.get("format", 1) >= 2:
        size = (resume["index"] + 1) * n_columns * 8
        if not path.is_file() or path.stat().st_size < size:
            raise ScenarioError(f"{path} is missing or shorter than its checkpoint; the run cannot be resumed")
        with open(path, "r+b") as fh:
            fh.truncate(size)
        before = np.fromfile(path, dtype="<f8").reshape(-1, n_columns).tolist()
    with open(path, "ab" if resume is not None else "wb", buffering=0) as fh:
        yield fh, before


def write_summary(out: Path, summary: dict):
    tmp = out / "summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2) + "\n")
    os.replace(tmp, out / "summary.json")


def _read_rows(path: Path) -> list[list[float]]:
    """The rows of result.csv as numbers (they are written as repr writes them, recorder.RowText, so they
    round-trip exactly)."""
    with open(path) as fh:
        lines = fh.read().splitlines()[1:]
    return [[float(x) for x in line.split(",")] for line in lines if line]


def score_summary(sc, t: np.ndarray) -> dict:
    """The summary.json entries of a Score (definitions: cmgphysics.scoring and orchestrator.columns)."""
    return {"h_ref": sc.h_ref, "min_m_rel": sc.min_m_rel, "min_m_rel_time": float(t[np.argmin(sc.m_rel)]),
            "encounters": [e.as_dict() for e in sc.encounters],
            "encounter_counts": sc.counts(), "torque_err_rms": sc.torque_err_rms,
            "torque_err_peak": sc.torque_err_peak, "time_err_gt_10pct": sc.time_err_gt,
            "time_err_to_95": sc.time_err_gt_to_reach,
            "t_lost_for_good": sc.t_lost_for_good, "envelope_reached": sc.envelope_reached,
            "t_reach_95": sc.t_reach, "goal_met": None if sc.reach is None else sc.goal_met}


def run_extent(sim):
    """The envelope's distance along a ray for the scores of ``sim``'s run (a CoSimulation or Wiring):
    compiled where its CmgArray FMU ships cmgsim's kernels (results.envelope_distance)."""
    from .reference import roles
    cmg = roles(sim.models).get("cmg")
    return envelope_distance(None if cmg is None else sim.instances[cmg].path)


def summarize(sim: CoSimulation, cols: list[str], data: np.ndarray, wall: float, extent=None) -> tuple[dict, object]:
    """(summary.json's contents, the run's Score or None) from the rows ``data`` (columns ``cols``);
    ``extent``: as for results.score_run."""
    from .reference import roles
    r = roles(sim.models)
    t = data[:, 0] if len(data) else np.array([])
    s = {"scenario": str(sim.scen.path), "stop_time": float(t[-1]) if len(t) else None,
         "steps": max(len(t) - 1, 0), "wall_time_s": round(wall, 4), "master": sim.scen.master,
         "step": sim.scen.step, "min_m": None, "min_m_rel": None, "min_m_rel_time": None,
         "first_singular_time": None, "first_singular_h": None, "final_att_error": None, "momentum_drift": None}
    m = column(cols, data, f"{r['steering']}.m") if "steering" in r and len(t) else None
    h = column(cols, data, f"{r['cmg']}.h") if "cmg" in r and len(t) else None
    if m is not None:
        s["min_m"] = float(np.min(m))           # the steering law's m, (N.m.s)^3: not scale-free
    scored = score_run(cols, data, sim.applied, sim.models, extent)
    if scored is not None:
        s.update(score_summary(scored, t))
        k = scored.first_singular_index
        if k is not None:
            s["first_singular_time"], s["first_singular_h"] = float(t[k]), float(np.linalg.norm(h[k]))
    if h is not None:
        s["max_h"] = float(np.max(np.linalg.norm(h, axis=1)))
        s.update(saturation(scored, t, h))
    failed = column(cols, data, f"{r['cmg']}.failed") if "cmg" in r and len(t) else None
    s["failures"] = [] if failed is None else [
        {"gimbal": i + 1, "time": float(t[np.argmax(failed[:, i] > 0.5)])}
        for i in range(failed.shape[1]) if np.any(failed[:, i] > 0.5)]
    if "spacecraft" in r and len(t):
        sc = r["spacecraft"]
        s["final_att_error"] = float(column(cols, data, f"{sc}.att_error")[-1])
        s.update(momentum_balance(cols, data, sim.applied, sc))
        s["completed"] = bool(s["final_att_error"] < COMPLETED_ATT_ERROR)
        if not s["completed"]:
            why = f"attitude error {s['final_att_error']:.3g} rad at t = {t[-1]:g} s"
            if s["first_singular_time"] is not None:
                why += (f"; the array met a singular configuration at t = {s['first_singular_time']:g} s "
                        f"(|h| = {s['first_singular_h']:.3f} N.m.s) and could not deliver the request")
            s["why_not_completed"] = why
    s["fmus"] = sim.models
    s["parameters"] = sim.applied
    s["warnings"] = list(sim.warnings)
    return s, scored


def _reference_summary(sim: CoSimulation, cols: list[str], data: np.ndarray) -> dict:
    from .reference import compare, reference_run, roles
    traj, why = reference_run(sim)
    if traj is None:
        return {"available": False, "why": why}
    r = roles(sim.models)
    sigma = column(cols, data, f"{r['cmg']}.gimbal_angle")
    q = column(cols, data, f"{r['spacecraft']}.q") if "spacecraft" in r else None
    err = compare(traj, data[:, 0], sigma, q)
    return {"available": True, **err}
