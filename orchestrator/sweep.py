"""Monte Carlo sweeps: many independent co-simulations of one scenario, with what varies drawn or gridded.

A sweep file (TOML; see sweeps/*.toml) names a base scenario and what varies::

    description = "..."
    scenario = "../scenarios/sim1_constant_torque.toml"   # relative to the sweep file
    runs = 500                 # random draws (default 1): the sweep runs every grid point for every
                               # draw, here 500 x 6 = 3000 runs (docs/sweeps.md)
    seed = 1                   # default 0

    [experiment]               # optional, on top of the scenario's: stop_time, step, master
    stop_time = 4.0

    [parameters]               # optional fixed parameter settings for every run
    "steering.C" = 1.25

    [inputs]                   # optional fixed values of inputs for every run (constants or tables)

    [vary]                     # instance.variable (a parameter or an unconnected input) = how it varies
    "steering.law" = {grid = [0, 1, 2, 3, 4, 5]}            # every value; a vector's values are lists
    "steering.torque_cmd" = {distribution = "unit_sphere"}  # uniform unit 3-vector
    "spacecraft.q_target" = {distribution = "random_attitude"}   # uniform unit quaternion, q[1] >= 0
    "cmg.gimbal_angle0" = {distribution = "uniform", low = -3.14, high = 3.14}  # per element
    "steering.C" = {distribution = "normal", mean = 1.0, std = 0.1}
    "steering.p" = {distribution = "choice", values = [1.0, 1.5, 2.0]}
    "cmg.gimbal_angle0" = {distribution = "zero_momentum"}   # random start of zero array momentum
    "steering.torque_cmd" = {distribution = "switching_unit_sphere", segments = [2, 3], duration = 4.0,
                             min_segment = 0.5}   # a unit request switching direction at random times
    "array.geometry" = {grid = ["pyramid4", "roof6"]}        # the array: each run on its FMUs (docs/arrays.md)

    [slews]                    # optional: closed-loop random slews (needs a Spacecraft and a CmgArray)
    angle_deg = [30, 180]      # slew angle, uniform in [low, high]; the axis uniform on the sphere
    momentum_ratio = [0.5, 1.2]   # ideal actuator's peak momentum / the envelope, uniform

A grid of arrays (``array.geometry``, keys of cmgphysics.kinematics.GEOMETRIES) runs each grid point
with that array's CmgArray and SteeringLaw, as ``--set array.geometry=KEY`` does; the base scenario must
fit every array ([array] total_momentum, inputs given as scalars), and [slews] and zero_momentum, designed
for one array, cannot go with it.

``[slews]`` (cmgphysics.slews) sets, per draw, the Spacecraft's q0 = q_target (x) r(axis, angle)
and its I, k and K: the scenario's (or [parameters]') times a scale s chosen so that the same slew
with an ideal actuator asks for a peak momentum of momentum_ratio x the envelope.  Draw r's axis,
angle and ratio are row r of default_rng([seed, crc32(name)]).<dist>(size=(runs, ...)) with name
slews.axis (standard_normal, normalized), slews.angle_deg and slews.momentum_ratio (uniform), as
for a [vary] variable: the first draws do not depend on runs; the ideal slew is integrated at the experiment's step to its stop time, and
its settling time is recorded beside the run's (``settling_delay``).

Reproducibility.  Every random draw is made up front in the parent process: the
values of variable K in draw r are row r of ``default_rng([seed, crc32(K)]).<dist>(size=(runs, n))``,
so a run's inputs depend only on the seed, the variable and the draw index, not on
the scheduler, the number of workers, or which other variables vary.  ``zero_momentum`` (a CmgArray's
gimbal_angle0 only) draws row r from ``default_rng([seed, crc32(K), r])``: angles uniform in
[-pi, pi), moved onto h(sigma) = 0 by Newton steps with the pseudoinverse
(:func:`cmgphysics.kinematics.zero_momentum_angles`; a start where Newton fails is replaced by the
next uniform draw of that row's stream).  ``switching_unit_sphere`` (a SteeringLaw's torque_cmd only)
also draws row r from ``default_rng([seed, crc32(K), r])``: the number of segments, the switch times
and the directions (:func:`orchestrator.run_list.switching_request`); the run's input is their
piecewise-constant table, and its row has the switch_ scores (docs/sweeps.md, "A switching request").  The geometry is the base's: the CmgArray's h_wheel and
skew_angle as the sweep's [parameters], else the scenario's, else the FMU's start values; they cannot
vary in the same sweep.  The runs are
ordered draw by draw (all grid points of draw 0, then of draw 1, ...) and
``run_id = draw * (number of grid points) + grid index``.

Each run is one call of :func:`orchestrator.outcome.run_one` (a co-simulation on FMU instances that
the worker's last run kept, reset by fmi2Reset, so as fresh ones, in a folder the worker's runs share
and its exit removes) in a worker process: a local
process pool (default: one worker per core) or, with ``scheduler``, an existing Dask
distributed cluster.  A run's spec names the scenario and the FMUs by content (their sha256,
:mod:`orchestrator.content`), so a Dask worker needs only cmgsim installed and no disk shared
with the client: each worker is sent the scenario's text and the FMUs' bytes once and keeps
them by hash, every run sends only its spec, and its row comes back as data (a run holds a
process-wide lock, so a worker with several threads still runs one co-simulation at a time).  Rows
are appended to ``OUT/runs.csv`` as runs finish (the order differs between
schedulers; ``run_id`` identifies a row); ``resume`` skips the run_ids already there.
``OUT/fmus/`` holds the FMUs every run of the sweep uses (a copy made when it starts,
reused on resume) and ``OUT/sweep.json`` what the rows came from (hashes of the sweep
file, the scenario and those FMUs); resume refuses rows whose sweep file, scenario or
FMUs changed.

Outcome of a run: the columns of runs.csv after the varied values are defined once, in
:mod:`orchestrator.columns` (``cmgsim report`` writes them into report.md); the scores behind them are
:mod:`cmgphysics.scoring`'s, with the thresholds of :mod:`cmgphysics.thresholds`.  Where the first
singular point is classified, the test is along the singular direction u, not along h: at a singular
point every h_i lies in the plane of g_i and u, so u . h = sum_i eps_i h_i |g_i x u| with eps_i = +-1;
it equals the envelope's extent along u exactly when all signs are +1 (saturation) and falls short by
2 h_i |g_i x u| for each element with eps_i = -1.  Along h itself the envelope's extent is no test:
where the envelope's normal is not radial, a saturated |h| is up to ~5 % below sum_i h_i |g_i x h/|h||.
After a gimbal failure (the CmgArray's ``failed`` inputs), u, the envelope and the radial extent are
those of the working gimbals, shifted by the momentum h_f of the failed ones, which hold their angles.

The code, by job: :mod:`orchestrator.sweep_file` (the schema, read and checked),
:mod:`orchestrator.run_list` (draws, [slews] and the run list), :mod:`orchestrator.outcome` (one run
and its row), :mod:`orchestrator.runs_csv` (runs.csv), this module (the process pool, Dask, the FMU
snapshot and the hashes that resume checks), :mod:`orchestrator.content` (the files of the runs by hash);
the commands are in :mod:`orchestrator.cli`.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from .content import CodeMismatch, as_named_here, check_code, code_digest, digest, materialize, sweep_content
from .outcome import failed_row, run_one
from .run_list import load_sweep, run_specs
from .runs_csv import RowWriter, read_rows, replace_rows
from .sweep_file import ARRAY_KEY, SweepError

# Imports of numpy and of the rest of the project happen inside the functions, here and in the modules
# above, so that importing the sweep costs nothing until it runs.  The FMU slaves run in the worker's
# own interpreter but import their bundled physics under private names (orchestrator/build.py), so a
# sweep's physics is that of its FMU snapshot (OUT/fmus) even when the project's sources are edited
# while it runs or before it is resumed.


@dataclass
class SweepResult:
    out_dir: Path
    total: int          #: runs in the sweep: draws x grid points
    skipped: int        #: already in runs.csv (resume)
    ran: int            #: run now
    failed: int         #: of those, outcome failed
    wall_time_s: float
    workers: str
    complete: bool
    count_text: str = ""   #: how the total comes about: runs (draws) x grid points (Sweep.count_text)


def _worker_main(conn, files: dict, scratch: str | None):
    """A worker process: run the specs that arrive on conn, one at a time, and send back each row.

    ``files``: {digest: path} of the sweep's files on this disk; ``scratch``: the folder for the worker's
    folder of runs."""
    # one worker per core: BLAS threads inside a worker would only compete with the other workers
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    from .run import Interrupted
    from .signals import Signals
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError, KeyboardInterrupt):
            return
        if msg is None:
            return
        if msg == "ping":
            conn.send(("pong", os.getpid()))
            continue
        try:
            with Signals() as signals:     # this process's SIGTERM or SIGINT stops the run between steps
                row = run_one(msg, files, stop=signals.stop, tmp_root=scratch)
            conn.send(("row", row))
        except Interrupted as exc:         # SIGTERM or Ctrl-C during a run: no row, stop
            conn.send(("interrupted", str(exc)))
            return
        except KeyboardInterrupt:
            return
        except Exception as exc:            # run_one keeps failures as rows; this is e.g. a pickling error
            conn.send(("error", f"{type(exc).__name__}: {exc}"))


class _Worker:
    """One worker process and the run it is busy with (each worker has its own pipe, so a worker that
    dies, however it dies, leaves no lock held: concurrent.futures.ProcessPoolExecutor can hang for
    good when a worker is killed while taking work from its shared queue)."""

    def __init__(self, ctx, files: dict | None = None, scratch: str | None = None):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_main, args=(child, files or {}, scratch), daemon=True,
                                name="cmgsim-sweep-worker")
        self.proc.start()
        child.close()
        self.spec = None

    def stop(self, wait: float = 5.0):
        try:
            self.conn.send(None)
        except (OSError, ValueError):
            pass
        self.proc.join(wait)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(5.0)
        self.conn.close()


def _workers_start(ctx) -> bool:
    """Whether a fresh worker process can answer a ping."""
    w = _Worker(ctx)
    try:
        w.conn.send("ping")
        return w.conn.poll(300) and w.conn.recv()[0] == "pong"
    except (EOFError, OSError):
        return False
    finally:
        w.stop(wait=1.0)


def _run_pool(specs: list[dict], workers: int, emit, files: dict, scratch: str):
    """Run specs in `workers` worker processes (spawned), one run each at a time; emit(row) as each ends.

    The workers share this disk: they find the files the specs name by digest at ``files``, {digest:
    path}, and make their folders of runs in ``scratch``.

    A run whose worker dies (a crash inside an FMU, or killed) is run once more in a fresh worker;
    if that one dies too, the run becomes a failed row, unless a fresh worker cannot even answer a
    ping (then workers cannot start at all and SweepError is raised, with no row written for it).
    A worker stopped by SIGTERM or SIGINT of its own (not the sweep's) is replaced and its run
    started again; only a signal to the sweep's own process stops the sweep.
    """
    import multiprocessing
    from collections import Counter, deque
    from multiprocessing.connection import wait

    ctx = multiprocessing.get_context("spawn")     # fresh interpreters: no FMU state inherited
    pending, deaths, interrupted = deque(specs), Counter(), 0
    pool = [_Worker(ctx, files, scratch) for _ in range(workers)]
    try:
        while True:
            for w in pool:
                if w.spec is None and pending:
                    w.spec = pending.popleft()
                    try:
                        w.conn.send(w.spec)
                    except (OSError, ValueError):
                        pass                    # a dead worker: its sentinel tells below
            busy = [w for w in pool if w.spec is not None]
            if not busy:
                break
            ready = set(wait([w.conn for w in busy] + [w.proc.sentinel for w in busy]))
            for k, w in enumerate(pool):
                if w.spec is None or not (w.conn in ready or w.proc.sentinel in ready):
                    continue
                msg = None
                try:
                    if w.conn.poll():
                        msg = w.conn.recv()
                except (EOFError, OSError):
                    msg = None
                if msg is not None and msg[0] != "interrupted":
                    kind, payload = msg
                    emit(payload if kind == "row" else failed_row(w.spec, payload))
                    w.spec = None
                    continue
                if msg is not None:                # the worker was signalled during the run and stops
                    interrupted += 1
                    if interrupted > 10 * workers:
                        raise KeyboardInterrupt(f"the workers keep being stopped by signals ({msg[1]})")
                    w.proc.join(10.0)
                    if w.proc.is_alive():
                        w.proc.terminate()
                    pending.appendleft(w.spec)
                    w.spec = None
                    w.conn.close()
                    pool[k] = _Worker(ctx, files, scratch)
                    continue
                if w.proc.is_alive():
                    continue
                spec, w.spec = w.spec, None       # the worker died during this run
                w.conn.close()
                pool[k] = _Worker(ctx, files, scratch)
                deaths[spec["run_id"]] += 1
                if deaths[spec["run_id"]] < 2:
                    pending.appendleft(spec)
                elif not _workers_start(ctx):
                    raise SweepError("the worker processes die before running anything (a script that "
                                     "starts a sweep must guard it with `if __name__ == \"__main__\":`, "
                                     "since each worker imports the main module)")
                else:
                    emit(failed_row(spec, f"the worker process died during this run, twice (exit code "
                                           f"{w.proc.exitcode}; a crash inside an FMU?)"))
    except BaseException:
        for w in pool:
            if w.proc.is_alive():
                w.proc.terminate()
        raise
    finally:
        for w in pool:
            w.stop(wait=5.0 if w.proc.is_alive() else 0.1)


def _held(bundle: dict) -> dict:
    """The bundle as a task's result, held by the worker that ran it, fetched from there by the others."""
    return bundle


def _run_shipped(spec: dict, bundle: dict, code: str) -> dict:
    """A run on a Dask worker: the bundle's files written to this worker's disk (once; content.materialize),
    then the run, whose row comes back as data (a failure's message naming the files as the client does).
    ``code``: the client's content.code_digest; a worker with another cmgsim raises CodeMismatch."""
    check_code(code)
    files = materialize(bundle)
    row = run_one(spec, files)
    row["outcome"] = as_named_here(row["outcome"], bundle, files)
    return row


def _run_dask(specs: list[dict], scheduler, emit, content):
    """Run specs on a Dask distributed cluster (an address or a Client); emit(row) as each finishes.

    The workers need to share no disk with this process: the scenario's text and the FMUs' bytes
    (content.bundle()) are one task's result, which every run's task depends on, so that a worker
    fetches them the first time it is given a run (from the worker that holds them, once: measured, 40
    runs on two workers, one transfer) and holds them for the sweep, writing them to its own disk once,
    by digest; every run's task carries only its spec, which names them by digest, and returns its row.
    (client.scatter(broadcast=True) pushes them to the workers there at the start, but with none there,
    as an adaptive cluster that grows from zero on demand starts, it fails after 30 s; a WorkerPlugin
    stays registered on the scheduler, bytes and all, after the sweep; Client.upload_file is for Python
    modules.)  A worker whose cmgsim is not this one (by the digest of its sources) stops the sweep with
    SweepError, the rows so far kept.
    """
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise SweepError("--scheduler needs dask.distributed: pip install 'dask[distributed]' "
                         "(or the project's [sweep] extra)") from None
    from .run import Interrupted
    own = not isinstance(scheduler, Client)
    if own:
        try:
            client = Client(scheduler, timeout=20)
        except (OSError, TimeoutError, ValueError) as exc:
            raise SweepError(f"--scheduler {scheduler}: cannot reach a Dask scheduler there ({exc})") from None
    else:
        client = scheduler
    bundle = None
    try:
        bundle = client.submit(_held, content.bundle(), pure=False,
                               key=f"cmgsim-files-{content.scenario[:16]}-{os.getpid()}-{id(specs)}")
        futures = client.map(_run_shipped, specs, bundle=bundle, code=code_digest(), pure=False,
                             key=[f"cmgsim-run-{s['run_id']}-{os.getpid()}-{id(specs)}" for s in specs])
        by_key = {f.key: s for f, s in zip(futures, specs)}
        for fut in as_completed(futures):
            try:
                row = fut.result()
            except Interrupted as exc:
                raise KeyboardInterrupt(str(exc)) from None
            except CodeMismatch as exc:
                client.cancel(futures)
                raise SweepError(f"{exc}: install cmgsim on every worker from the same sources as here "
                                 f"(docs/command_line.md, sweeps on a Dask cluster)") from None
            except Exception as exc:       # e.g. KilledWorker: a run that kept killing its workers
                row = failed_row(by_key[fut.key], f"{type(exc).__name__}: {exc}")
            emit(row)
            fut.release()
    finally:
        if bundle is not None:
            bundle.release()
        if own:
            client.close()


def _fmu_hashes(folder: Path) -> dict[str, str]:
    return {f.name: digest(f.read_bytes()) for f in sorted(Path(folder).glob("*.fmu"))}


def _snapshot_fmus(fmu_dir, dest: Path) -> Path:
    """Copy the current FMUs of fmu_dir (rebuilt first if stale) to dest, the folder every run uses.

    The runs use dest with run_scenario(rebuild=False): a source file saved while the sweep runs
    rebuilds nothing under them (workers rebuilding one folder at once would corrupt it, and the runs
    would no longer all use the same FMUs).
    """
    from .build import ensure_fmus
    src = ensure_fmus(Path(fmu_dir))
    dest.mkdir(parents=True, exist_ok=True)
    for f in sorted(Path(src).glob("*.fmu")):
        shutil.copy2(f, dest / f.name)
    return dest


def _thresholds() -> dict:
    """The scoring thresholds the rows were computed with (sweep.json)."""
    from cmgphysics import thresholds
    return {k: getattr(thresholds, k) for k in dir(thresholds) if k.isupper()}


def run_sweep(sweep_path, out_dir=None, workers: int | None = None, scheduler=None, resume: bool = False,
              limit: int | None = None, fmu_dir="build/fmus", progress=None,
              retry_failed: bool = False) -> SweepResult:
    """Run (or continue) a sweep; see the module docstring and `cmgsim sweep --help`.

    ``scheduler``: None for a local process pool of ``workers`` (default os.cpu_count()) processes,
    else a Dask scheduler address (or a dask.distributed.Client).  ``limit``: run at most this many
    of the runs not yet in runs.csv (the rest is left for ``resume``).  ``retry_failed`` (with
    ``resume``): drop the rows whose outcome is failed from runs.csv and run them again.
    ``progress(done, total, failed)``: called once before the first run and after every row, with the
    rows in runs.csv (those of earlier sessions too), the sweep's runs and the failed rows of this call.
    A KeyboardInterrupt (Ctrl-C, or a signal handler of the caller's raising it) stops the sweep with
    every finished row in runs.csv; the sweep installs no signal handler.
    Raises SweepError for a mistake in the sweep file or the request, before anything runs, or when a
    Dask worker's cmgsim is not this one (every finished row kept).
    """
    out = Path(out_dir) if out_dir is not None else Path("out") / Path(sweep_path).stem
    csv_path, meta_path = out / "runs.csv", out / "sweep.json"
    fmus = out / "fmus"
    if limit is not None and limit < 0:
        raise SweepError(f"--limit {limit}: the number of runs to run must be >= 0")
    if resume and not csv_path.is_file():
        raise SweepError(f"{out}: nothing to resume (no runs.csv); leave out --resume to start the sweep there")
    existing = read_rows(csv_path) if csv_path.is_file() and csv_path.stat().st_size > 0 else None
    continuing = resume and existing is not None and bool(existing[1])
    # a sweep continues on its own snapshot of the FMUs, as it is; a new one on fmu_dir's, built if stale
    sw = load_sweep(sweep_path, fmus, rebuild=False) if continuing else load_sweep(sweep_path, fmu_dir)
    meta = {"sweep": str(Path(sweep_path).resolve()), "description": sw.description,
            "scenario": str(sw.scenario), "runs": sw.total, "seed": sw.seed,
            "sweep_sha256": digest(sw.text.encode()),
            "scenario_sha256": digest(sw.scenario.read_bytes()), "columns": sw.columns,
            "thresholds": _thresholds()}
    done: set[int] = set()
    if existing is not None:
        if not resume:
            raise SweepError(f"{csv_path} exists: pass --resume to continue that sweep, or choose another --out")
        old = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
        meta["fmus"] = _fmu_hashes(fmus)
        for key, what in (("sweep_sha256", f"the sweep file {sweep_path}"), ("scenario_sha256",
                          f"the scenario {sw.scenario}"), ("fmus", f"the FMUs in {out / 'fmus'}")):
            if old.get(key) != meta[key]:
                raise SweepError(f"{out}: cannot resume: {what} changed since its rows were written; "
                                 f"start a new --out")
        header, rows = existing
        if header != sw.columns:       # read under today's names (orchestrator.columns.RENAMED)
            extra, missing = [c for c in header if c not in sw.columns], [c for c in sw.columns if c not in header]
            what = (f"it has column {extra[0]!r}, which this sweep does not write" if extra else
                    f"it has no column {missing[0]!r}" if missing else "its columns are in another order")
            raise SweepError(f"{csv_path}: cannot resume: {what}; start a new --out")
        if retry_failed:
            rows = [r for r in rows if not r["outcome"].startswith("failed")]
            replace_rows(csv_path, header, rows)
        done = {int(r["run_id"]) for r in rows}
    if scheduler is None:
        workers = (os.cpu_count() or 1) if workers is None else workers
        if workers < 1:
            raise SweepError(f"--workers {workers}: need at least 1")
    out.mkdir(parents=True, exist_ok=True)
    if not done:                     # a new sweep (or one with no row yet): copy the current FMUs
        _snapshot_fmus(fmu_dir, fmus)
        meta["fmus"] = _fmu_hashes(fmus)
    meta_path.write_text(json.dumps(meta, indent=2) + "\n")

    arrays = next((v.spec["grid"] for v in sw.vary if v.key == ARRAY_KEY), [])
    content = sweep_content(sw.scenario, fmus, arrays)
    todo = [s for s in run_specs(sw, content) if s["run_id"] not in done]
    if limit is not None:
        todo = todo[:max(limit, 0)]
    # the local pool's workers make their folders of runs in here, so that one left by a killed worker
    # goes too (a Dask worker uses its own disk)
    scratch = tempfile.mkdtemp(prefix="cmgsim-sweep-") if scheduler is None else None
    writer = RowWriter(csv_path, sw.columns)
    progress = progress or (lambda done, total, failed: None)
    failed = 0
    ran = 0

    def emit(row):
        nonlocal failed, ran
        writer.write(row)
        ran += 1
        failed += str(row["outcome"]).startswith("failed")
        progress(len(done) + ran, sw.total, failed)

    t0 = time.perf_counter()
    try:
        progress(len(done), sw.total, 0)
        if todo:
            if scheduler is None:
                _run_pool(todo, min(workers, len(todo)), emit, content.paths, scratch)
            else:
                _run_dask(todo, scheduler, emit, content)
    finally:
        writer.close()
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)
    label = f"{workers} worker process{'es' if workers != 1 else ''}" if scheduler is None else \
        f"Dask scheduler {scheduler if isinstance(scheduler, str) else 'client'}"
    return SweepResult(out, sw.total, len(done), ran, failed, round(time.perf_counter() - t0, 3), label,
                       len(done) + ran == sw.total, count_text=sw.count_text)
