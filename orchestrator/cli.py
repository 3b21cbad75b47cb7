"""cmgsim command line: a thin layer that maps arguments to one library call each.

Heavy imports happen inside the branch that needs them so that --help is instant.
User mistakes end in a one-line message and exit status 2 (1 for a failed
simulation, STOPPED for one stopped by a signal); --debug shows the traceback instead.
"""
from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path

from .errors import UsageError, UserError


def _floats(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def _law(text: str) -> int | str:
    """--law: a steering law's code or its name (cmgphysics.steering.LAWS resolves either)."""
    return int(text) if text.strip().isdigit() else text.strip()


def _array(key: str | None, h_wheel: float, skew_deg: float | None):
    """The array of --array (None: the FMUs'), --h-wheel and --skew (None: the array's own); a value it
    cannot take is the user's mistake."""
    from cmgphysics.kinematics import DEFAULT_GEOMETRY, GEOMETRIES
    geometry = DEFAULT_GEOMETRY if key is None else GEOMETRIES.get(key)
    if geometry is None:
        raise UsageError(f"--array {key!r}: no such array; choose one of {', '.join(GEOMETRIES)}")
    try:
        return geometry.array(h_wheel, skew_deg)
    except ValueError as exc:
        raise UsageError(f"--array {geometry.key} with --h-wheel {h_wheel!r}, --skew {skew_deg!r}: {exc}") from None


def _figure_format(args, out: str | None = None):
    """The FigureFormat of --format (default: the suffix of ``out`` if it names a format, else png) and
    --dpi."""
    from .plots import DEFAULT_DPI, FORMATS, FigureFormat
    suffix = Path(out).suffix.lower().lstrip(".") if out else ""
    fmt = args.format or (suffix if suffix in FORMATS else "png")
    return FigureFormat(fmt, args.dpi if args.dpi is not None else DEFAULT_DPI)


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive whole number, got {text!r}")
    return value


def _figure_options(parser, what: str = "the figure"):
    """--format and --dpi, the same on every command that writes figures."""
    from .plots import DEFAULT_DPI, FORMATS
    parser.add_argument("--format", choices=FORMATS, help=f"file format of {what} (default png)")
    parser.add_argument("--dpi", type=_positive_int,
                        help=f"resolution of {what} in PNG, dots per inch (default {DEFAULT_DPI}; 300 for print)")


def cmd_singularity_envelope(args) -> int:
    from .plots import envelope_figure
    out = envelope_figure(_array(args.array, 1.0, args.skew), Path(args.out), fmt=_figure_format(args, args.out))
    print(f"wrote {out}")
    return 0


def cmd_singularity_classify(args) -> int:
    import numpy as np
    from cmgphysics.singularity import classify
    sigma = np.asarray(args.sigma, dtype=float)
    array = _array(args.array, args.h_wheel, args.skew)
    if sigma.size != array.n:
        raise UsageError(f"--sigma needs {array.n} gimbal angles for the {array.name}, got {sigma.size}")
    if args.deg:
        sigma = np.deg2rad(sigma)
    print(classify(array, sigma).describe())
    return 0


def cmd_reference(args) -> int:
    from .monolithic import reference_scenario, scenario_path
    from .scenario import ScenarioError, parse_set
    if args.dt is not None and not (math.isfinite(args.dt) and args.dt > 0):
        raise UsageError(f"--dt {args.dt!r} must be a positive number of seconds")
    try:
        overrides = [parse_set(x) for x in args.set]
        res = reference_scenario(scenario_path(args.scenario), overrides, args.out, args.fmus, args.step,
                                 args.stop, args.dt, figures=_figure_format(args).as_dict())
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None
    print(format_summary(res.summary, res.out_dir, res.replaced))
    return 0


def cmd_compare(args) -> int:
    from .monolithic import compare_results
    from .scenario import ScenarioError
    try:
        rows = compare_results(args.a, args.b)
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None
    width = max([len("column")] + [len(r[0]) for r in rows])
    print(f"{'column':<{width}}  max |a - b|  at t (s)")
    for name, diff, t in rows:
        print(f"{name:<{width}}  {diff:11.3e}  {t:g}")
    return 0


def cmd_build(args) -> int:
    from .build import array_specs, build_fmus
    models = None if not args.array else [s.model for key in args.array for s in array_specs(key)]
    for model, path in build_fmus(args.out, models).items():
        print(f"built {path}")
    return 0


def cmd_validate(args) -> int:
    """Validate the FMUs as they are; without --fmus, build into --out those that are missing first (and
    say so), never replacing one that is there."""
    from .build import FMUS, array_specs, build_fmus, missing_and_stale
    from .validate import format_table, validate_all
    folder = Path(args.fmus or args.out)
    if folder.exists() and not folder.is_dir():
        raise UsageError(f"{folder} is a file, not a folder of FMUs")
    specs = list(FMUS) if not args.array else [s for key in args.array for s in array_specs(key)]
    paths = {spec.model: folder / f"{spec.model}.fmu" for spec in specs}
    missing, stale = missing_and_stale(folder, list(paths)) if folder.is_dir() else (list(paths), [])
    if missing and args.fmus:
        raise UsageError(f"no FMU at {', '.join(str(paths[m]) for m in missing)} "
                         f"(build them with `cmgsim build --out {folder}"
                         f"{''.join(f' --array {k}' for k in args.array or ())}`)")
    if missing:
        for model in build_fmus(folder, missing):
            print(f"cmgsim: {paths[model]} was missing: built it", file=sys.stderr)
    for model in stale:
        print(f"cmgsim: note: {paths[model]} is older than the sources; validating it as it is "
              f"(`cmgsim build --out {folder}` rebuilds it)", file=sys.stderr)
    checks = validate_all(paths)
    print(format_table(checks))
    return 0 if all(c.ok for c in checks) else 1


class Bar:
    """A one-line progress bar on stderr when it is a terminal; silent otherwise.  The one bar of the
    command line: the steps of a run, the runs of a sweep."""

    def __init__(self, unit: str, enabled: bool | None = None):
        import time
        self.unit, self.clock = unit, time.perf_counter
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.shown = False
        self.last = self.t0 = 0.0
        self.start = None          #: done at the first update, for the rate

    def update(self, done: int, total: int, failed: int = 0):
        if not self.enabled:
            return
        now = self.clock()
        if self.start is None:
            self.start, self.t0 = done, now
        elif now - self.last < 0.2 and done < total:
            return
        self.last, self.shown = now, True
        frac = done / max(total, 1)
        eta = ""
        if done > self.start and done < total:
            left = (now - self.t0) / (done - self.start) * (total - done)
            eta = f"  eta {left / 60:.0f} min" if left >= 90 else f"  eta {left:.0f} s"
        bad = f"  {failed} failed" if failed else ""
        sys.stderr.write(f"\r[{'#' * int(25 * frac):<25}] {done}/{total} {self.unit}{bad}{eta}   ")
        sys.stderr.flush()

    def close(self):
        if self.shown:
            sys.stderr.write("\n")
            sys.stderr.flush()
            self.shown = False


#: the exit status of a command stopped by Ctrl-C or SIGTERM (run, resume, sweep, any other), as a shell's
#: for SIGINT; 2 is a user's mistake, 1 a failed simulation or an internal error
STOPPED = 130


def _simulate(fn, *args, **kwargs) -> int:
    """Run a simulation call with a progress bar and the process's SIGTERM and SIGINT, and map its
    outcomes to exit statuses (2 bad input, 1 failed, STOPPED stopped).

    A signal while the run steps stops it between two steps (after a checkpoint if it has them); once
    it reports "finishing", a signal interrupts the monolithic reference or the figure, and the run
    writes the summary of all it did.
    """
    from .master import SimulationError
    from .run import Interrupted
    from .scenario import ScenarioError
    from .signals import Signals
    bar = Bar("steps")

    def progress(stage, done, total):
        if stage == "steps":
            bar.update(done, total)
        elif stage == "building":
            print(f"cmgsim: building the FMUs into {kwargs.get('fmu_dir', 'build/fmus')}/ (missing or older than "
                  f"their sources; a minute or so)", file=sys.stderr)
        else:
            bar.close()
            signals.raising = True

    def warn(text):
        bar.close()
        print(f"cmgsim: WARNING: {text}", file=sys.stderr)
    try:
        with Signals() as signals:
            try:
                res = fn(*args, progress=progress, stop=signals.stop, warn=warn, **kwargs)
            finally:
                bar.close()
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None
    except SimulationError as exc:
        folder = getattr(exc, "folder", None)
        print(f"cmgsim: simulation failed: {exc}"
              + (f"\n  what it computed is in {folder}/" if folder else ""), file=sys.stderr)
        return 1
    except Interrupted as exc:
        print(f"cmgsim: {exc}", file=sys.stderr)
        return STOPPED
    print(format_summary(res.summary, res.out_dir, res.replaced))
    return 0


def cmd_run(args) -> int:
    from .run import run_scenario
    from .scenario import ScenarioError, parse_set
    try:
        overrides = [parse_set(x) for x in args.set]
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None
    variables = None if args.variables is None else [p for text in args.variables for p in _patterns(text)]
    return _simulate(run_scenario, args.scenario, overrides, args.out, args.step, args.master, fmu_dir=args.fmus,
                     checkpoint_every=args.checkpoint_every, stop_time=args.stop,
                     figures=not args.no_figure and _figure_format(args).as_dict(),
                     compare_reference=not args.no_reference,
                     output_interval=args.output_interval, variables=variables)


def _patterns(text: str) -> list[str]:
    """--variables 'spacecraft.*,cmg.gimbal_angle': the patterns, split at commas outside brackets."""
    return [p.strip() for p in re.split(r",(?![^\[]*\])", text) if p.strip()]


def cmd_resume(args) -> int:
    from .run import resume_run
    return _simulate(resume_run, args.dir)


def cmd_export_ssp(args) -> int:
    from .wiring import Wiring, builtin_models
    from .build import ensure_fmus
    from .scenario import ScenarioError, load_scenario, parse_set
    from .ssp import export_ssp
    try:
        overrides = [parse_set(x) for x in args.set]
        scen = load_scenario(args.scenario)
        sim = Wiring(scen, ensure_fmus(Path(args.fmus), builtin_models(scen, overrides)), overrides)
        out = export_ssp(sim, args.output)
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None
    print(f"wrote {out}")
    return 0


def cmd_env(args) -> int:
    from .hostenv import shell_exports
    try:
        print(shell_exports())
    except RuntimeError as exc:
        raise UsageError(str(exc)) from None
    return 0


def cmd_describe(args) -> int:
    from .build import FMUS, ensure_fmus
    from .describe import tables_markdown, update_readme
    if args.columns_doc:
        from .columns import DOC_END, DOC_START, definitions_markdown
        try:
            changed = update_readme(Path(args.columns_doc), definitions_markdown(), DOC_START, DOC_END)
        except (OSError, ValueError) as exc:
            raise UsageError(str(exc)) from None
        print(f"{args.columns_doc}: {'updated' if changed else 'already up to date'}")
        return 0
    folder = ensure_fmus(Path(args.fmus))
    tables = tables_markdown({spec.model: folder / f"{spec.model}.fmu" for spec in FMUS})
    if args.readme:
        from fmus.lifecycle import host_guide_markdown

        from .describe import HOST_END, HOST_START
        try:
            changed = update_readme(Path(args.readme), tables)
            changed = update_readme(Path(args.readme), host_guide_markdown(), HOST_START, HOST_END) or changed
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        print(f"{args.readme}: {'updated' if changed else 'already up to date'}")
    else:
        print(tables, end="")
    return 0


def cmd_sweep(args) -> int:
    from .signals import Signals
    from .sweep import run_sweep
    from .sweep_file import SweepError
    if args.workers is not None and args.scheduler:
        raise UsageError("give --workers or --scheduler, not both (a Dask cluster has its own workers)")
    try:
        if args.retry_failed and not args.resume:
            raise SweepError("--retry-failed goes with --resume")
        bar = Bar("runs")
        try:
            with Signals(raising=True):      # SIGTERM as Ctrl-C: the sweep stops, its finished rows kept
                res = run_sweep(args.sweep, args.out, args.workers, args.scheduler, args.resume, args.limit,
                                args.fmus, progress=bar.update, retry_failed=args.retry_failed)
        finally:
            bar.close()
    except SweepError as exc:
        raise UsageError(str(exc)) from None
    except KeyboardInterrupt as exc:
        out = Path(args.out) if args.out else Path("out") / Path(args.sweep).stem
        why = f" ({exc})" if str(exc) else ""
        print(f"cmgsim: interrupted{why}; the finished runs are in {out}/runs.csv: continue with --resume",
              file=sys.stderr)
        return STOPPED
    print(f"{args.sweep}: {res.count_text}; ran {res.ran} in {res.wall_time_s:.1f} s on {res.workers}"
          + (f", {res.skipped} already in runs.csv" if res.skipped else "")
          + f"; {res.failed} failed; {res.skipped + res.ran}/{res.total} done")
    print(f"  wrote {res.out_dir}/runs.csv" + ("" if res.complete else "; the rest with --resume")
          + f"; `cmgsim report {res.out_dir}` for the table")
    return 0


def cmd_report(args) -> int:
    from .report import ReportError, write_report
    try:
        table, figures = write_report(Path(args.dir), _figure_format(args))
    except ReportError as exc:
        raise UsageError(str(exc)) from None
    print(table, end="")
    print(f"wrote {Path(args.dir) / 'report.md'}" + "".join(f", {p}" for p in figures))
    return 0


def cmd_plan(args) -> int:
    import time

    import numpy as np

    from cmgphysics.planning import plan
    from .plan import PlanError, goal_text, problem

    if args.ds is not None and not (args.ds > 0 and math.isfinite(args.ds)):
        raise PlanError(f"--ds {args.ds!r} must be positive (rad of arc length)")
    if not (args.max_arc > 0 and math.isfinite(args.max_arc)):
        raise PlanError(f"--max-arc {args.max_arc!r} must be positive (rad)")
    array, law, params, torque, sigma0, step, what, cmg = problem(args)
    t0 = time.perf_counter()
    try:
        p = plan(array, law, torque, sigma0, params, dt=step, ds=args.ds, max_arc=args.max_arc)
    except ValueError as exc:       # e.g. a start with no null motion to trace
        raise PlanError(str(exc)) from None
    wall = time.perf_counter() - t0
    deg = np.degrees
    M = p.manifold
    h0 = float(np.linalg.norm(M.h0))
    print(f"plan for {what}, law {law.code} {law.name}, from sigma0 = "
          f"({', '.join(f'{x:.2f}' for x in deg(sigma0))}) deg (|h| = {h0:.4f} N.m.s), steering every {step:g} s")
    shape = f"a closed loop of {M.loop_length:.3f} rad" if M.closed else \
        f"{M.forward.length:.3f} rad along +N ({M.forward.end}), {M.backward.length:.3f} rad along -N ({M.backward.end})"
    passed = len(M.forward.passed) + len(M.backward.passed)
    print(f"  null manifold of sigma0: {shape}, |h - h0| <= {M.max_h_error:.1e} N.m.s along it"
          + (f"; stepped across {passed} near-rank-deficient point(s)" if passed else ""))
    print(f"  candidates every {args.ds:g} rad of arc length: {p.available}; scored {len(p.evaluated)}, "
          f"nearest first ({wall:.1f} s)")
    print(f"  from the start as given:  {goal_text(p.start.score)}")
    print(f"  from the preferred start: {goal_text(p.best.score)}")
    print(f"  preferred gimbal angles: ({', '.join(f'{x:.2f}' for x in deg(p.preferred))}) deg")
    if p.improved:
        print(f"  repositioning: {p.arc_length:.3f} rad of torque-free null motion before the torque starts, "
              f"{p.reposition_time:.3f} s at |sigma_dot|_2 <= {params.rate_norm_max:g} rad/s (no gimbal "
              f"acceleration limit modelled)")
        print(f"  to run the maneuver from there: --set {cmg}.gimbal_angle0="
              + ",".join(f"{x:.6f}" for x in p.preferred))
    else:
        print("  repositioning: none (the start as given is the nearest best)")
    if not p.best.goal_met:
        print("  no start on the traced manifold meets the goal for this request and law")
    return 0


def format_summary(s: dict, out_dir, replaced: bool = False) -> str:
    from cmgphysics.scoring import MAX_REACH_DIRECTIONS
    from cmgphysics.thresholds import SINGULAR_M_REL, TORQUE_LOST

    def num(x, fmt=".4g", unit=""):
        return "-" if x is None else f"{x:{fmt}}{unit}"
    reached = s.get("envelope_reached")
    reached = (f"{reached:.3f} of the envelope" if reached is not None else
               f"not scored (the request takes more than {MAX_REACH_DIRECTIONS} directions)")
    lines = [f"{s['scenario']}: {s['steps']} steps of {s['step']} s ({s['master']}) in {s['wall_time_s']:.2f} s wall",
             f"  min m_rel {num(s['min_m_rel'])} (m / h_ref^3) at t = {num(s['min_m_rel_time'], '.3f', ' s')}; "
             f"first m_rel < {SINGULAR_M_REL}: "
             + ("never" if s["first_singular_time"] is None else
                f"t = {s['first_singular_time']:.3f} s with |h| = {s['first_singular_h']:.4f} N.m.s")]
    for e in s.get("encounters", []):
        lines.append(f"  singular {e['kind']} from t = {e['start']:.3f} s for {e['duration']:.3f} s (min m_rel "
                     f"{e['min_m_rel']:.3g}), " + ("escaped" if e["escaped"] else "to the end"))
    if s.get("torque_err_rms") is not None:
        lines.append(f"  torque error before saturation: RMS {s['torque_err_rms']:.3g}, peak {s['torque_err_peak']:.3g}, "
                     f"> {TORQUE_LOST:.0%} for {s['time_err_gt_10pct']:.3f} s; envelope reached along the request: "
                     f"{reached}")
    for f in s.get("failures", []):
        lines.append(f"  gimbal {f['gimbal']} failed at t = {f['time']:g} s")
    if s.get("saturation_time") is not None:
        lines.append(f"  the array saturated at t = {s['saturation_time']:.3f} s, |h| = {s['saturation_h']:.4f} N.m.s")
    if s.get("final_att_error") is not None:
        ext = s.get("external_impulse") or 0.0
        lines.append(f"  final attitude error {s['final_att_error']:.3e} rad; momentum "
                     + (f"balance residual {s['momentum_drift']:.2e} N.m.s against an external impulse of "
                        f"{ext:.4g} N.m.s" if ext else f"drift {s['momentum_drift']:.2e} N.m.s") + "; maneuver "
                     + ("completed" if s["completed"] else f"NOT completed: {s['why_not_completed']}"))
    ref = s.get("reference")
    if ref:
        if ref["available"]:
            txt = f"  against the monolithic reference: gimbal angles within {ref['gimbal_angle_max_rad']:.2e} rad"
            if "final_attitude_rad" in ref:
                txt += f", final attitude within {ref['final_attitude_rad']:.2e} rad"
            lines.append(txt)
        else:
            lines.append(f"  no monolithic reference: {ref['why']}")
    lines += [f"  WARNING: {w}" for w in s.get("warnings", [])]
    lines.append(f"  wrote {out_dir}/result.csv, summary.json" + "".join(f", {p}" for p in s.get("figures", []))
                 + (f"; they replace the earlier run's in {out_dir}" if replaced else ""))
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cmgsim", description=__doc__.splitlines()[0])
    p.add_argument("--debug", action="store_true", help="show Python tracebacks")
    sub = p.add_subparsers(dest="command", required=True)

    sg = sub.add_parser("singularity", help="singularity analysis of a CMG array (thesis ch. III)")
    sgs = sg.add_subparsers(dest="what", required=True)
    env = sgs.add_parser("envelope", help="draw the singular surfaces in the h1-h3 plane (thesis Fig. 6)")
    env.add_argument("--out", default="out/envelope.png", help="figure file to write (its suffix: the format)")
    env.add_argument("--array", help="the array, by its key in cmgphysics.kinematics.GEOMETRIES (default: the FMUs' own)")
    env.add_argument("--skew", type=float, help="skew angle, deg (default: the array's own)")
    _figure_options(env)
    env.set_defaults(func=cmd_singularity_envelope)
    cl = sgs.add_parser("classify", help="rank, manipulability, singular direction and type of a configuration")
    cl.add_argument("--sigma", type=_floats, required=True, help="gimbal angles, comma-separated (rad unless --deg)")
    cl.add_argument("--deg", action="store_true", help="--sigma is in degrees")
    cl.add_argument("--h-wheel", type=float, default=1.0, help="wheel momentum, N.m.s")
    cl.add_argument("--array", help="the array, by its key in cmgphysics.kinematics.GEOMETRIES (default: the FMUs' own)")
    cl.add_argument("--skew", type=float, help="skew angle, deg (default: the array's own)")
    cl.set_defaults(func=cmd_singularity_classify)

    b = sub.add_parser("build", help="build the three FMUs with pythonfmu (or an array's, --array)")
    b.add_argument("--out", default="build/fmus", help="folder for the .fmu files")
    b.add_argument("--array", action="append", metavar="KEY",
                   help="build the CmgArray_KEY and SteeringLaw_KEY of this array instead (a key of "
                        "cmgphysics.kinematics.GEOMETRIES; repeatable); the default pyramid4 is CmgArray, SteeringLaw")
    b.set_defaults(func=cmd_build)
    v = sub.add_parser("validate", help="fmpy validation and a short standalone run of each FMU, as they are")
    v.add_argument("--fmus", help="folder with built FMUs, all three required (default: --out)")
    v.add_argument("--out", default="build/fmus",
                   help="folder of the FMUs when --fmus is not given; only those missing there are built")
    v.add_argument("--array", action="append", metavar="KEY",
                   help="validate the FMUs of this array (CmgArray_KEY, SteeringLaw_KEY) instead; repeatable")
    v.set_defaults(func=cmd_validate)

    r = sub.add_parser("run", help="co-simulate a scenario through the FMUs")
    r.add_argument("scenario", help="scenario TOML file (see scenarios/)")
    r.add_argument("--set", action="append", default=[], metavar="INSTANCE.VAR=VALUE",
                   help="set a parameter, or an unconnected input to a constant (repeatable; vectors as 1,2,3, "
                        "an element as inst.var[2]=1)")
    r.add_argument("--out", help="output folder (default out/ and the figure's name: the scenario, the law, "
                                 "every other --set); the run writes in OUT/unfinished/ and replaces the "
                                 "earlier run in OUT only once its steps are done")
    r.add_argument("--output-interval", type=float, metavar="T",
                   help="seconds between the rows of result.csv, a whole multiple of the step (default: the "
                        "scenario's [output] interval, else every step); the first and last rows are always written")
    r.add_argument("--variables", action="append", metavar="PATTERNS",
                   help="the columns of result.csv: glob patterns over instance.variable, comma-separated or "
                        "repeated, a vector by its base name, e.g. 'spacecraft.*,cmg.gimbal_angle' (default: the "
                        "scenario's [output] variables, else all); the summary and figures still read everything")
    r.add_argument("--step", type=float, help="communication step, s")
    r.add_argument("--stop", type=float, help="stop time, s (default: the scenario's)")
    r.add_argument("--master", choices=["gauss-seidel", "jacobi"], help="master algorithm")
    r.add_argument("--fmus", default="build/fmus", help="folder of the built FMUs (built there if missing)")
    r.add_argument("--no-reference", action="store_true",
                   help="skip the comparison with the monolithic reference (an in-process ODE of the same system)")
    r.add_argument("--no-figure", action="store_true", help="write no figure (matplotlib is then not even imported)")
    r.add_argument("--checkpoint-every", type=float, metavar="T",
                   help="write the state of every FMU and of the master every T simulated seconds")
    _figure_options(r)
    r.set_defaults(func=cmd_run)
    rs = sub.add_parser("resume", help="continue a checkpointed run to its stop time")
    rs.add_argument("dir", help="the stopped run's output folder (its steps so far are in DIR/unfinished/)")
    rs.set_defaults(func=cmd_resume)

    e = sub.add_parser("export-ssp", help="write a scenario as an SSP 1.0 package")
    e.add_argument("scenario", help="scenario TOML file")
    e.add_argument("-o", "--output", required=True, help="the .ssp file to write")
    e.add_argument("--set", action="append", default=[], metavar="INSTANCE.VAR=VALUE", help="override a parameter")
    e.add_argument("--fmus", default="build/fmus", help="folder of the built FMUs (built there if missing)")
    e.set_defaults(func=cmd_export_ssp)

    en = sub.add_parser("env", help="print the environment a non-Python FMI host needs (LD_PRELOAD etc.)")
    en.set_defaults(func=cmd_env)

    d = sub.add_parser("describe", help="the FMUs' variable tables (Markdown), from their modelDescription")
    d.add_argument("--fmus", default="build/fmus", help="folder of the built FMUs (built there if missing)")
    d.add_argument("--readme", metavar="PAGE",
                   help="update the generated blocks of this page (docs/fmus.md) instead of printing")
    d.add_argument("--columns-doc", metavar="PAGE",
                   help="instead, update the table of runs.csv's columns in this page (docs/sweeps.md)")
    d.set_defaults(func=cmd_describe)

    sw = sub.add_parser("sweep", help="Monte Carlo sweep: many co-simulations of one scenario",
                              description="Run every run of a sweep file (see sweeps/ and docs/sweeps.md) as an "
                                          "independent co-simulation: every grid point for each of the file's "
                                          "`runs` random draws, runs x grid points in all; rows stream to "
                                          "OUT/runs.csv.")
    sw.add_argument("sweep", help="sweep TOML file (see sweeps/)")
    sw.add_argument("--out", help="output folder (default out/<sweep name>)")
    sw.add_argument("--workers", type=int, help="local worker processes (default: one per core)")
    sw.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on an existing Dask distributed cluster instead, e.g. tcp://host:8786 (its "
                        "workers need cmgsim installed, no disk shared with this machine)")
    sw.add_argument("--resume", action="store_true", help="continue OUT/runs.csv, skipping the run_ids in it")
    sw.add_argument("--retry-failed", action="store_true",
                   help="with --resume: run the runs whose row says failed again (their rows are replaced)")
    sw.add_argument("--limit", type=int, metavar="N", help="run at most N of the remaining runs")
    sw.add_argument("--fmus", default="build/fmus", help="folder of the built FMUs (built there if missing)")
    sw.set_defaults(func=cmd_sweep)

    rp = sub.add_parser("report", help="per-law table and figures of a sweep's runs.csv",
                              description="Turn DIR/runs.csv into a per-law table (printed and written to "
                                          "DIR/report.md) and figures (DIR/*.png).")
    rp.add_argument("dir", help="a sweep's output folder (holding runs.csv)")
    _figure_options(rp, "the figures")
    rp.set_defaults(func=cmd_report)

    pl = sub.add_parser(
        "plan", help="preferred gimbal angles: null motion to a start that meets the goal, before the torque",
        description="For an open-loop request known in advance, search the start's null manifold (gimbal "
                    "angles with the same momentum, reached by torque-free null motion) for the nearest "
                    "start from which the steering law meets the benchmark's goal; print it, the scores from "
                    "both starts and the repositioning time.  Nothing is co-simulated (in-process).")
    pl.add_argument("scenario", nargs="?", help="open-loop scenario TOML (CmgArray + SteeringLaw); optional with --torque")
    pl.add_argument("--torque", type=float, nargs=3, metavar=("X", "Y", "Z"), help="constant request, N.m")
    pl.add_argument("--law", type=_law, help="steering law, code or name, e.g. 8 or dsea (default: the scenario's, "
                                             "else the FMU's)")
    pl.add_argument("--sigma0", type=_floats, help="start gimbal angles, comma-separated (rad unless --deg)")
    pl.add_argument("--deg", action="store_true", help="--sigma0 is in degrees")
    pl.add_argument("--set", action="append", default=[], metavar="INSTANCE.VAR=VALUE",
                   help="override a parameter (repeatable; vectors as 1,2,3), e.g. steering.sda_sv_min=0.05")
    pl.add_argument("--step", type=float, help="steering (communication) step, s (default: the scenario's, else 0.01)")
    pl.add_argument("--ds", type=float, default=0.1, help="candidate spacing along the manifold, rad (default 0.1)")
    pl.add_argument("--max-arc", type=float, default=2 * math.pi,
                   help="how far along the manifold each way, rad (default 2 pi)")
    pl.set_defaults(func=cmd_plan)

    ref = sub.add_parser(
        "reference", help="the monolithic reference of a scenario, written like a run",
        description="Integrate a scenario's system in one ODE, in-process (RK4, no FMU stepped), and write "
                    "result.csv, summary.json and the figure as `cmgsim run` does (the same columns where the "
                    "reference has the quantity), recorded at the scenario's communication points; "
                    "`cmgsim compare` then compares it with a run.")
    ref.add_argument("scenario", help="scenario TOML file, or sim1 / sim2 for the thesis's open-loop cases")
    ref.add_argument("--set", action="append", default=[], metavar="INSTANCE.VAR=VALUE",
                     help="override a parameter (repeatable; vectors as 1,2,3), e.g. steering.law=0")
    ref.add_argument("--out", help="output folder (default: the run's default folder with _reference)")
    ref.add_argument("--step", type=float, help="communication step, s: the rows' spacing (default: the scenario's)")
    ref.add_argument("--stop", type=float, help="stop time, s (default: the scenario's)")
    ref.add_argument("--dt", type=float, help="RK4 step, s, dividing the communication step "
                     "(default: the largest up to 1 ms open loop, 5 ms closed loop)")
    ref.add_argument("--fmus", default="build/fmus",
                     help="folder of the built FMUs, whose model descriptions the scenario is checked against")
    _figure_options(ref)
    ref.set_defaults(func=cmd_reference)

    cp = sub.add_parser("compare", help="max |difference| per column of two result.csv files",
                        description="Compare DIR_A/result.csv with DIR_B/result.csv (a run and its reference, "
                                    "or two runs) column by column, over the columns both have; their rows "
                                    "must be at the same times.")
    cp.add_argument("a", metavar="DIR_A")
    cp.add_argument("b", metavar="DIR_B")
    cp.set_defaults(func=cmd_compare)
    return p


def _save_traceback() -> str:
    """The current exception's traceback in a file of its own; its path."""
    import tempfile
    import traceback
    fd, path = tempfile.mkstemp(prefix="cmgsim-traceback-", suffix=".txt")
    with open(fd, "w") as fh:
        fh.write(f"cmgsim {' '.join(sys.argv[1:])}\n\n{traceback.format_exc()}")
    return path


def _joined_lists(argv: list[str]) -> list[str]:
    """argv with each comma-separated list that starts with a minus sign joined to its option
    (`--sigma0 -45,45,-45,45` as `--sigma0=-45,45,-45,45`): argparse takes a value that starts with -
    for an option unless it is a single negative number."""
    out = []
    for arg in argv:
        if out and out[-1].startswith("--") and "=" not in out[-1] and re.match(r"-[0-9.]", arg) and "," in arg:
            out[-1] = f"{out[-1]}={arg}"
        else:
            out.append(arg)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(_joined_lists(sys.argv[1:] if argv is None else list(argv)))
    try:
        return args.func(args)
    except UserError as exc:
        if args.debug:
            raise
        print(f"cmgsim: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if args.debug:
            raise
        print("cmgsim: interrupted", file=sys.stderr)
        return STOPPED
    except Exception as exc:     # not the user's mistake: a bug in cmgsim, shown as one
        if args.debug:
            raise
        print(f"cmgsim: internal error (a bug in cmgsim, not in what you gave it): {type(exc).__name__}: "
              f"{exc}; the traceback is in {_save_traceback()}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
