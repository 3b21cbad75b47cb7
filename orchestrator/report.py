"""A sweep's runs.csv as a per-law comparison table (Markdown) and figures.

Per steering law, over the runs that did not fail:

* the fraction that met an *internal singularity before saturation*: at the first m_rel < 0.05,
  u . h < 0.98 x the saturation envelope's extent along u, u the singular direction there
  (cmgphysics.thresholds.INTERNAL_FRACTION; see orchestrator.sweep for why along u);
* the fraction whose first singular point was at the envelope (saturation), the fraction that
  *stalled* (no m_rel < 0.05, yet at the stop time |torque - request| > 10 % of the request,
  cmgphysics.thresholds.TORQUE_LOST) and the fraction that did none of these;
* the fraction that never came within 10 % of the envelope (max |h| < FAR_FRACTION = 0.9 of the
  envelope's distance along h: the momentum the array could not use);
* the median time with more than 10 % torque error over the whole run;
* medians of the momentum used (max |h|, and that |h| over the envelope's distance along h), of
  min m_rel, of the time to the first singular point (over the runs that had one), of the settling
  time (closed-loop sweeps, over the runs that settled) and of the wall time per run.

Every fraction comes with its 95 % Wilson score interval.  A second table, *Scores* (the columns of
orchestrator.columns, from cmgphysics.scoring), gives per law the fraction that met the steering benchmark's goal
(t_reach_95 <= GOAL_T_REACH and time_err_to_95 <= GOAL_T_ERR), the fractions with an internal
encounter and trapped at one, the encounters of each class, the median and 95th percentile of the time
with more than 10 % torque error, and medians of the RMS torque error, the envelope reached and
t_reach_95.  A third compares every two laws on the goal over the draws both ran (the draw and every
varied value but the law equal): the pairs where only A met it, only B, and the exact McNemar p-value
(two-sided binomial test of the discordant pairs, p = 1/2).  report.md ends with the definitions of
runs.csv's columns (orchestrator.columns: name, unit, meaning).

Rows are grouped by law and, where the sweep has grids besides the law's (a tuning sweep), by the
setting of those grid variables too (:func:`grid_columns`).

A sweep with [slews] (closed-loop random slews) gets a section *Closed-loop slews*: per law the slews
completed (settled within SETTLE_DEG by the stop time), the settling delay against the ideal actuator,
the torque error and completion per momentum-ratio bin (RATIO_BINS; with its 95 % interval), the paired comparisons of
completion, and the figure ``closed_loop.png`` (settling delay against the momentum ratio).

A sweep of switching requests (distribution = "switching_unit_sphere"; docs/sweeps.md) gets a section
*Switching requests*: per law the switching goal (switch_goal_met) with its interval, the time with
more than 10 % torque error over the segments and in the worst one, the last segment's reach and
shortfall, and the paired comparisons of the switching goal; the constant request's goal is empty for
its runs, so the goal figures are not drawn.

Figures (matplotlib, Agg): where runs are scored on the goal (open loop), ``goal.png`` (per law the
fractions that met the goal and that were trapped at an internal singularity, with their intervals),
``error_time.png`` (the distribution of
the time with more than 10 % torque error on the way to 95 % of the envelope), ``min_m_hist.png`` (histogram of min
m_rel per law) and
``h_vs_envelope.png`` (the momentum along the singular direction u at the first singular point,
u . h, against the envelope's extent along u: saturation on the diagonal, internal singular points
below it).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from .columns import NUMERIC, SWITCH_PREFIX
from .errors import UserError

#: the columns a runs.csv must have; the other outcome columns read as empty where an older sweep lacks them
REQUIRED = ("run_id", "law", "outcome")

#: a run whose largest |h| stays below this fraction of the envelope's distance along h never got near it
FAR_FRACTION = 0.9
#: the columns a sweep's [slews] adds (orchestrator.sweep.SLEW_COLUMNS) start with this
SLEW_PREFIX = "slew."
#: the momentum-ratio bins of the closed-loop table and figure (ideal peak momentum / envelope)
RATIO_BINS = (0.5, 0.7, 0.9, 1.0, 1.1, 1.2)


class ReportError(UserError):
    """runs.csv missing or not a sweep's."""


def law_name(code: int) -> str:
    from cmgphysics.steering import LAWS
    return LAWS[code].name if code in LAWS else f"law {code}"


def grid_columns(rows: list[dict]) -> list[str]:
    """The varied columns that take more than one value within a draw (over the runs that did not fail):
    a grid besides the law's (a random draw is the same for every grid point of its draw)."""
    from .columns import is_score
    cols = [c for c in (rows[0] if rows else {}) if c not in ("run_id", "draw", "law") and not is_score(c)]
    first: dict = {}
    grid = set()
    for r in rows:
        if r["outcome"].startswith("failed"):
            continue
        seen = first.setdefault(r.get("draw"), {})
        for c in cols:
            if seen.setdefault(c, r.get(c)) != r.get(c):
                grid.add(c)
    return [c for c in cols if c in grid]


def _groups(rows: list[dict]) -> list[tuple[tuple, str, list[dict]]]:
    """(key, label, rows) per law and setting of the other grid variables, in law then grid order."""
    grid = grid_columns(rows)
    out: dict[tuple, list[dict]] = {}
    for r in rows:
        out.setdefault((r["law"], tuple(r.get(c) for c in grid)), []).append(r)

    def label(key):
        law, values = key
        setting = ", ".join(f"{c.split('.', 1)[-1]} = {v}" for c, v in zip(grid, values))
        return f"{law} {law_name(law)}" + (f" ({setting})" if setting else "")
    return [(k, label(k), out[k]) for k in sorted(out, key=lambda k: (k[0], [str(v) for v in k[1]]))]


def load_runs(folder: Path) -> list[dict]:
    """The rows of folder/runs.csv with numbers parsed (None where empty)."""
    from .runs_csv import read_rows
    path = Path(folder) / "runs.csv"
    if not path.is_file():
        raise ReportError(f"{path}: no such file (run `cmgsim sweep SWEEP.toml --out {folder}` first)")
    header, rows = read_rows(path)
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        raise ReportError(f"{path}: not a sweep's runs.csv (no column {', '.join(missing)})")
    if not rows:
        raise ReportError(f"{path}: no runs yet")
    out = []
    for k, r in enumerate(rows, start=2):
        try:
            row = dict(r, run_id=int(r["run_id"]), law=int(r["law"]))
            for c in (*NUMERIC, *(c for c in header if c.startswith((SLEW_PREFIX, SWITCH_PREFIX)))):
                row[c] = float(r[c]) if r.get(c, "") != "" else None
        except ValueError as exc:
            raise ReportError(f"{path}:{k}: {exc}") from None
        out.append(row)
    return out


@dataclass
class LawStats:
    law: int
    runs: int
    failed: int
    internal: int
    saturation: int
    stalled: int           #: torque lost at the end, never m_rel < 0.05
    clear: int             #: never m_rel < 0.05, torque delivered
    median_max_h: float | None
    median_max_h_frac: float | None
    median_min_m: float | None
    median_t_first_singular: float | None
    singular: int          #: runs with a first singular point
    median_settling_time: float | None
    settled: int
    closed_loop: int       #: runs with an attitude error
    median_wall_time_s: float | None
    median_time_err_total: float | None = None
    far: int = 0           #: max |h| < FAR_FRACTION x the envelope's distance along h
    label: str = ""        #: the law, and the setting of the other grid variables if any

    @property
    def completed(self) -> int:
        return self.runs - self.failed

    def fraction(self, count: int) -> float | None:
        return count / self.completed if self.completed else None


def _percentile(values, q: float) -> float | None:
    """The q-th percentile (numpy's linear one) of the values that are not None or NaN."""
    import numpy as np
    vals = [v for v in values if v is not None and not math.isnan(v)]
    return float(np.percentile(vals, q)) if vals else None


def _median(values) -> float | None:
    return _percentile(values, 50)


def _markdown(head: list[str], rows: list[list[str]]) -> str:
    """A Markdown table."""
    line = "| {} |\n".format
    return line(" | ".join(head)) + "|" + "---|" * len(head) + "\n" + "".join(line(" | ".join(r)) for r in rows)


def law_stats(rows: list[dict]) -> list[LawStats]:
    """One LawStats per law (and setting of the other grid variables), in law order."""
    out = []
    for (law, _), label, mine in _groups(rows):
        good = [r for r in mine if not r["outcome"].startswith("failed")]
        sing = [r for r in good if r["t_first_singular"] is not None]
        closed = [r for r in good if r["final_att_error"] is not None]
        settled = [r for r in closed if r["settling_time"] is not None]
        out.append(LawStats(
            law, len(mine), len(mine) - len(good),
            sum(r["outcome"] == "internal_singularity" for r in good),
            sum(r["outcome"] == "saturation" for r in good),
            sum(r["outcome"] == "stalled" for r in good),
            sum(r["outcome"] == "ok" for r in good),
            _median(r["max_h"] for r in good), _median(r["max_h_frac"] for r in good),
            _median(r["min_m_rel"] for r in good), _median(r["t_first_singular"] for r in sing), len(sing),
            _median(r["settling_time"] for r in settled), len(settled), len(closed),
            _median(r["wall_time_s"] for r in mine), _median(r["time_err_gt_10pct_total"] for r in good),
            sum(r["max_h_frac"] is not None and r["max_h_frac"] < FAR_FRACTION for r in good), label))
    return out


#: two-sided 95 % normal quantile of the Wilson intervals
Z95 = 1.959963984540054


def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float] | None:
    """Wilson score interval of a binomial fraction k/n (95 % by default); None for n = 0."""
    if n <= 0:
        return None
    p, z2 = k / n, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def mcnemar_exact(a_only: int, b_only: int) -> float:
    """Exact McNemar test: two-sided binomial p-value of the discordant pairs (a_only of a_only + b_only
    under p = 1/2), doubled from the smaller tail and capped at 1."""
    n = a_only + b_only
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(a_only, b_only) + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)


def fraction_text(count: int, n: int) -> str:
    """'0.750 (3/4; 0.301-0.954)': the fraction, the counts and the 95 % Wilson interval."""
    if n <= 0:
        return "-"
    lo, hi = wilson_interval(count, n)
    return f"{count / n:.3f} ({count}/{n}; {lo:.3f}-{hi:.3f})"


def _frac(s: LawStats, count: int) -> str:
    return fraction_text(count, s.completed)


def _num(x, fmt: str = ".3g", unit: str = "") -> str:
    return "-" if x is None else f"{x:{fmt}}{unit}"


def markdown_table(stats: list[LawStats]) -> str:
    closed = any(s.closed_loop for s in stats)
    head = ["law", "runs", "internal singularity before saturation", "saturation first", "stalled (no m_rel < 0.05)",
            "none of these", "failed", f"max \\|h\\| < {FAR_FRACTION} envelope", "median max \\|h\\| (N.m.s)",
            "median max \\|h\\| / envelope along h", "median min m_rel", "median t of first m_rel < 0.05",
            "median time with error > 10 % (whole run)"]
    if closed:
        head.append("median settling time (settled)")
    head.append("median wall time per run")
    rows = []
    for s in stats:
        cells = [s.label, str(s.runs), _frac(s, s.internal), _frac(s, s.saturation),
                 _frac(s, s.stalled), _frac(s, s.clear), str(s.failed), _frac(s, s.far), _num(s.median_max_h, ".3f"),
                 _num(s.median_max_h_frac, ".3f"), _num(s.median_min_m, ".2g"),
                 "-" if s.median_t_first_singular is None else f"{s.median_t_first_singular:.3f} s ({s.singular})",
                 _num(s.median_time_err_total, ".2f", " s")]
        if closed:
            cells.append("-" if s.median_settling_time is None else
                         f"{s.median_settling_time:.2f} s ({s.settled}/{s.closed_loop})")
        cells.append(_num(s.median_wall_time_s, ".2f", " s"))
        rows.append(cells)
    return _markdown(head, rows)


@dataclass
class ScoreStats:
    """One law's scores over its runs that did not fail (orchestrator.columns defines the columns)."""

    law: int
    completed: int
    scored: int            #: runs with goal_met (reach computed)
    goal: int              #: of those, goal_met = 1
    internal_runs: int     #: runs with an internal (non-saturation) encounter
    trapped_internal: int  #: runs that end in an internal encounter
    classes: dict          #: {class: encounters of it, summed over the runs}
    median_time_err: float | None
    p95_time_err: float | None
    median_torque_err_rms: float | None
    median_envelope_reached: float | None
    median_t_reach_95: float | None
    reached_95: int        #: runs with a t_reach_95
    label: str = ""        #: the law, and the setting of the other grid variables if any
    median_time_err_to_95: float | None = None


def trapped_internal(row: dict) -> bool:
    """The run ends in an internal encounter: its ``trapped`` class is one other than saturation."""
    return row.get("trapped") not in (None, "", "saturation")


def score_stats(rows: list[dict]) -> list[ScoreStats]:
    """One ScoreStats per law, in law order."""
    from cmgphysics.scoring import CLASSES
    out = []
    for (law, _), label, mine in _groups(rows):
        good = [r for r in mine if not r["outcome"].startswith("failed")]
        scored = [r for r in good if r.get("goal_met") is not None]
        terr = [r.get("time_err_gt_10pct") for r in good]
        reach = [r for r in good if r.get("t_reach_95") is not None]
        out.append(ScoreStats(
            law, len(good), len(scored), sum(r["goal_met"] == 1 for r in scored),
            sum((r.get("n_internal") or 0) > 0 for r in good),
            sum(map(trapped_internal, good)),
            {k: int(sum(r.get(f"n_{k}") or 0 for r in good)) for k in CLASSES},
            _median(terr), _percentile(terr, 95), _median(r.get("torque_err_rms") for r in good),
            _median(r.get("envelope_reached") for r in good), _median(r["t_reach_95"] for r in reach), len(reach),
            label, _median(r.get("time_err_to_95") for r in good)))
    return out


def scores_table(stats: list[ScoreStats]) -> str:
    """Per law: the goal's fraction, encounters and torque error, every fraction with its 95 % interval."""
    from cmgphysics.scoring import CLASSES
    from cmgphysics.thresholds import GOAL_REACH, GOAL_T_ERR, GOAL_T_REACH
    head = ["law", f"goal met (reach {GOAL_REACH} by {GOAL_T_REACH} s, error > 10 % for <= {GOAL_T_ERR} s on the way)",
            "runs with an internal encounter", "trapped at an internal singularity",
            *(f"{k} encounters" for k in CLASSES), "time error > 10 % on the way to 0.95: median",
            "time error > 10 % before saturation: median", "95th percentile",
            "median RMS torque error", "median envelope reached", "median t_reach_95 (runs)"]
    return _markdown(head, [
        [s.label, fraction_text(s.goal, s.scored),
         fraction_text(s.internal_runs, s.completed), fraction_text(s.trapped_internal, s.completed),
         *(str(s.classes[k]) for k in CLASSES), _num(s.median_time_err_to_95, ".3f", " s"),
         _num(s.median_time_err, ".3f", " s"),
         _num(s.p95_time_err, ".3f", " s"), _num(s.median_torque_err_rms, ".3g"),
         _num(s.median_envelope_reached, ".3f"),
         "-" if s.median_t_reach_95 is None else f"{s.median_t_reach_95:.2f} s ({s.reached_95})"]
        for s in stats])


def _pair_key(r: dict, grid: list[str]) -> tuple:
    """What a run shares with the runs of the other laws and settings on the same draw: the draw and
    every varied value but the law's and the grid's."""
    from .columns import is_score
    skip = {"run_id", "law", *grid}
    return tuple((k, v) for k, v in sorted(r.items()) if k not in skip and not is_score(k))


@dataclass
class Paired:
    law_a: int
    law_b: int
    pairs: int
    a_only: int            #: pairs where A met the goal and B did not
    b_only: int
    p: float               #: exact McNemar p-value
    label_a: str = ""      #: the law and its setting of the other grid variables
    label_b: str = ""


def paired_goal(rows: list[dict]) -> list[Paired]:
    """Every two laws (or settings) compared on the goal over the draws both ran (and neither failed or
    left unscored)."""
    return paired(rows, lambda r: None if r.get("goal_met") is None else r["goal_met"] == 1)


def paired(rows: list[dict], success) -> list[Paired]:
    """Every two laws (or settings) compared on ``success(row)`` (True, False, or None: not judged) over
    the draws both ran and neither failed."""
    grid = grid_columns(rows)
    groups = []
    for (law, _), label, mine in _groups(rows):
        met = {_pair_key(r, grid): success(r) for r in mine if not r["outcome"].startswith("failed")}
        met = {k: v for k, v in met.items() if v is not None}
        if met:
            groups.append((law, label, met))
    out = []
    for i, (a, la, ma) in enumerate(groups):
        for b, lb, mb in groups[i + 1:]:
            common = ma.keys() & mb.keys()
            a_only = sum(ma[k] and not mb[k] for k in common)
            b_only = sum(mb[k] and not ma[k] for k in common)
            out.append(Paired(a, b, len(common), a_only, b_only, mcnemar_exact(a_only, b_only), la, lb))
    return out


def paired_table(pairs: list[Paired]) -> str:
    return _markdown(["law A", "law B", "pairs", "A-only", "B-only", "p (exact McNemar)"],
                     [[q.label_a, q.label_b, str(q.pairs), str(q.a_only), str(q.b_only), f"{q.p:.3g}"]
                      for q in pairs])


def switching_goal(r: dict) -> bool | None:
    """The switching goal of a row (switch_goal_met), None where the request was not switching."""
    return None if r.get("switch_goal_met") is None else r["switch_goal_met"] == 1


def switching_table(rows: list[dict]) -> str:
    """Per law (and setting), over the runs with a switching request that did not fail: the switching
    goal's fraction, the time with error > 10 % over the segments and in the worst one, the last
    segment's reach and shortfall (orchestrator.columns, SWITCH)."""
    from cmgphysics.thresholds import GOAL_REACH, GOAL_T_ERR, TORQUE_LOST
    head = ["law", f"switching goal met (error > {TORQUE_LOST * 100:g} % for <= {GOAL_T_ERR:g} s over the segments, "
                   f"last segment short by <= {1 - GOAL_REACH:.2g})",
            "time error > 10 % over the segments: median", "95th percentile", "worst segment's: median",
            "last segment's reach: median", "last segment's shortfall: median"]
    out = []
    for _, label, mine in _groups(rows):
        good = [r for r in mine if not r["outcome"].startswith("failed") and switching_goal(r) is not None]
        if not good:
            continue
        total = [r["switch_err_time_total"] for r in good]
        out.append([label, fraction_text(sum(map(switching_goal, good)), len(good)), _num(_median(total), ".3f", " s"),
                    _num(_percentile(total, 95), ".3f", " s"),
                    _num(_median(r["switch_err_time_worst"] for r in good), ".3f", " s"),
                    _num(_median(r["switch_reach_last"] for r in good), ".3f"),
                    _num(_median(r["switch_shortfall"] for r in good), ".3g")])
    return _markdown(head, out)


def slew_completed(r: dict) -> bool | None:
    """A closed-loop slew completed: settled within SETTLE_DEG by the stop time (None: open loop)."""
    return None if r.get("final_att_error") is None else r["settling_time"] is not None


def slew_on_time(r: dict) -> bool | None:
    """A [slews] run completed within ON_TIME_S of the ideal actuator's settling time (None: not a slew)."""
    from cmgphysics.thresholds import ON_TIME_S
    done = slew_completed(r)
    if done is None or r.get(f"{SLEW_PREFIX}ideal_settling_time") is None:
        return None
    return done and r.get("settling_delay") is not None and r["settling_delay"] <= ON_TIME_S


def _closed_loop_runs(rows: list[dict]) -> list[dict]:
    """The rows that did not fail and have an attitude error (closed loop)."""
    return [r for r in rows if not r["outcome"].startswith("failed") and slew_completed(r) is not None]


def is_slew_sweep(rows: list[dict]) -> bool:
    return any(r.get(f"{SLEW_PREFIX}ideal_settling_time") is not None for r in rows)


def _ratio_bin(r: dict) -> int | None:
    x = r.get(f"{SLEW_PREFIX}momentum_ratio")
    if x is None:
        return None
    for k in range(len(RATIO_BINS) - 1):
        if x < RATIO_BINS[k + 1] or k == len(RATIO_BINS) - 2:
            return k
    return None


def closed_loop_table(rows: list[dict]) -> str:
    """Per law (and setting), over a [slews] sweep's runs that did not fail: the slews completed, the
    settling delay against the ideal actuator, the torque error, and completion per momentum-ratio bin."""
    from cmgphysics.thresholds import ON_TIME_S
    bins = [f"{a:g}-{b:g}" for a, b in zip(RATIO_BINS, RATIO_BINS[1:])]
    head = ["law", "slews completed", f"on time (delay <= {ON_TIME_S:g} s)", "settling delay: median", "90th percentile", "largest",
            "median settling time / ideal", "median RMS torque error", "time error > 10 %: median",
            *(f"completed, ratio {b}" for b in bins)]
    out = []
    for _, label, mine in _groups(rows):
        good = _closed_loop_runs(mine)
        done = [r for r in good if slew_completed(r)]
        delay = [r.get("settling_delay") for r in done]
        ratio = [r["settling_time"] / r[f"{SLEW_PREFIX}ideal_settling_time"] for r in done
                 if r.get(f"{SLEW_PREFIX}ideal_settling_time")]
        per_bin = []
        for k in range(len(bins)):
            sel = [r for r in good if _ratio_bin(r) == k]
            done_here = sum(map(slew_completed, sel))
            per_bin.append(f"{done_here}/{len(sel)} ({'{:.2f}-{:.2f}'.format(*wilson_interval(done_here, len(sel)))})"
                           if sel else "-")
        on_time = sum(bool(slew_on_time(r)) for r in good)
        out.append([label, fraction_text(len(done), len(good)), fraction_text(on_time, len(good)),
                    _num(_median(delay), ".2f", " s"),
                    _num(_percentile(delay, 90), ".2f", " s"),
                    _num(max((d for d in delay if d is not None), default=None), ".2f", " s"),
                    _num(_median(ratio), ".3f"), _num(_median(r.get("torque_err_rms") for r in good), ".3g"),
                    _num(_median(r.get("time_err_gt_10pct") for r in good), ".2f", " s"), *per_bin])
    return _markdown(head, out)


def closed_loop_figure(rows: list[dict], path: Path, fmt=None) -> Path:
    """Per law: the settling delay against the ideal actuator over the momentum ratio (completed slews),
    and the slews not completed marked at the top."""
    from .plots import legend_above, save_figure, subplots
    fig, ax = subplots(figsize=(8.0, 4.6))
    groups = _groups(rows)
    top = max([r.get("settling_delay") or 0.0 for r in rows] + [1.0]) * 1.15
    for k, (_, label, mine) in enumerate(groups):
        good = _closed_loop_runs(mine)
        x = [r[f"{SLEW_PREFIX}momentum_ratio"] for r in good if slew_completed(r)]
        y = [r["settling_delay"] for r in good if slew_completed(r)]
        miss = [r[f"{SLEW_PREFIX}momentum_ratio"] for r in good if not slew_completed(r)]
        ax.scatter(x, y, s=7, color=f"C{k % 10}", alpha=0.6, label=f"{label} ({len(miss)} not completed)")
        ax.scatter(miss, [top * (1.0 - 0.02 * k)] * len(miss), marker="x", s=14, color=f"C{k % 10}")
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel("momentum ratio: ideal actuator's peak momentum / envelope")
    ax.set_ylabel("settling time - ideal actuator's (s); x: not settled")
    ax.grid(alpha=0.3)
    legend_above(ax, ncol=2)
    return save_figure(fig, path, fmt)


def _panels(n: int):
    from .plots import subplots
    cols = min(3, n)
    rows = math.ceil(n / cols)
    fig, axes = subplots(rows, cols, figsize=(4.2 * cols, 3.3 * rows), squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    return fig, list(axes.flat[:n])


def min_m_figure(rows: list[dict], path: Path, fmt=None) -> Path:
    import numpy as np
    from matplotlib.ticker import MaxNLocator
    from .plots import legend_above, save_figure
    from cmgphysics.thresholds import SINGULAR_M_REL
    good = [r for r in rows if not r["outcome"].startswith("failed") and r["min_m_rel"] is not None]
    laws = sorted({r["law"] for r in good})
    fig, axes = _panels(max(len(laws), 1))
    floor = 1e-8
    top = max([r["min_m_rel"] for r in good] + [1.0])
    bins = np.logspace(math.log10(floor), math.log10(top) + 0.05, 41)
    for ax, law in zip(axes, laws):
        m = np.clip([r["min_m_rel"] for r in good if r["law"] == law], floor, None)
        ax.hist(m, bins=bins, color="C0")
        ax.axvline(SINGULAR_M_REL, color="C3", ls="--", lw=1, label=f"m_rel = {SINGULAR_M_REL}")
        ax.set_xscale("log")
        ax.set_xlabel(f"min m_rel over the run (values < {floor:g} at {floor:g})")
        ax.set_ylabel("runs")
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))       # counts
        legend_above(ax, ncol=1, title=f"{law} {law_name(law)} ({len(m)} runs)", title_fontsize=10)
    fig.suptitle("Minimum scale-free manipulability m_rel = m / h_ref^3 per run")
    return save_figure(fig, path, fmt)


def h_envelope_figure(rows: list[dict], path: Path, fmt=None) -> Path:
    import numpy as np
    from .plots import legend_above, save_figure
    from cmgphysics.thresholds import INTERNAL_FRACTION
    good = [r for r in rows if not r["outcome"].startswith("failed")]
    laws = sorted({r["law"] for r in good})
    fig, axes = _panels(max(len(laws), 1))
    pts = [r for r in good if r["hu_at_first_singular"] is not None and r["envelope_at_first_singular"] is not None]
    hi = max([r["envelope_at_first_singular"] for r in pts] + [r["hu_at_first_singular"] for r in pts] + [1.0])
    lo = min([r["envelope_at_first_singular"] for r in pts] + [hi]) * 0.95
    for ax, law in zip(axes, laws):
        mine = [r for r in pts if r["law"] == law]
        for kind, color in (("internal_singularity", "C3"), ("saturation", "C0")):
            sel = [r for r in mine if r["outcome"] == kind]
            ax.scatter([r["envelope_at_first_singular"] for r in sel], [r["hu_at_first_singular"] for r in sel],
                       s=6, color=color, alpha=0.6, label=f"{kind.replace('_', ' ')} ({len(sel)})")
        x = np.array([lo, hi * 1.02])
        ax.plot(x, x, color="k", lw=0.8, label="u.h = envelope")
        ax.plot(x, INTERNAL_FRACTION * x, color="k", lw=0.8, ls=":", label=f"{INTERNAL_FRACTION} x envelope")
        clear = sum(r["outcome"] in ("ok", "stalled") for r in good if r["law"] == law)
        ax.set_xlim(lo, hi * 1.02)
        ax.set_ylim(0, hi * 1.05)
        ax.set_xlabel("envelope extent along u (N.m.s)")
        ax.set_ylabel("u.h at first m_rel < 0.05 (N.m.s)")
        legend_above(ax, ncol=2, title=f"{law} {law_name(law)}" + (f" ({clear} never singular)" if clear else ""),
                     title_fontsize=10)
    fig.suptitle("Momentum along the singular direction u at the first m_rel < 0.05, against the envelope along u")
    return save_figure(fig, path, fmt)


def goal_figure(rows: list[dict], path: Path, fmt=None) -> Path:
    """Per law (and setting): the fraction that met the goal and the fraction trapped at an internal
    singularity, each with its 95 % Wilson interval."""
    import numpy as np
    from .plots import save_figure, subplots
    from cmgphysics.thresholds import GOAL_REACH, GOAL_T_ERR, GOAL_T_REACH
    stats = score_stats(rows)
    fig, ax = subplots(figsize=(8.0, 0.42 * len(stats) + 1.6))
    y = np.arange(len(stats))[::-1]
    for k, (what, color, off) in enumerate((("goal", "C2", 0.17), ("trapped", "C3", -0.17))):
        for yi, s in zip(y, stats):
            count, n = (s.goal, s.scored) if what == "goal" else (s.trapped_internal, s.completed)
            if n:
                lo, hi = wilson_interval(count, n)
                f = count / n
                ax.errorbar(f, yi + off, xerr=[[max(f - lo, 0.0)], [max(hi - f, 0.0)]], fmt="o", color=color,
                            ms=5, capsize=3, label=None if yi != y[0] else
                            (f"goal met: {GOAL_REACH:.0%} of the envelope by {GOAL_T_REACH:g} s, error > 10 % "
                             f"for <= {GOAL_T_ERR:g} s" if what == "goal" else "trapped at an internal singularity"))
    ax.set_yticks(y)
    ax.set_yticklabels([s.label for s in stats], fontsize=8)
    ax.set_xlim(-0.02, 1.02)
    ax.set_xlabel("fraction of runs (95 % Wilson interval)")
    ax.grid(axis="x", alpha=0.3)
    ax.legend(fontsize=8, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=1, frameon=False)
    fig.tight_layout()
    return save_figure(fig, path, fmt)


def error_time_figure(rows: list[dict], path: Path, fmt=None) -> Path:
    """Per law (and setting): the distribution of the time with more than 10 % torque error on the way
    to 95 % of the envelope (time_err_to_95, an empirical CDF), with the goal's bound."""
    import numpy as np
    from .plots import legend_above, save_figure, subplots
    from cmgphysics.thresholds import GOAL_T_ERR
    fig, ax = subplots(figsize=(8.0, 4.6))
    styles = ["-", "--", ":", "-."]
    drawn = False
    for k, (_, label, mine) in enumerate(_groups(rows)):
        x = np.sort([r["time_err_to_95"] for r in mine if not r["outcome"].startswith("failed")
                     and r.get("time_err_to_95") is not None])
        if x.size:
            ax.step(np.concatenate([[0.0], x]), np.arange(x.size + 1) / x.size, where="post", lw=1.3,
                    ls=styles[(k // 10) % len(styles)], color=f"C{k % 10}", label=label)
            drawn = True
    ax.axvline(GOAL_T_ERR, color="k", lw=0.8, ls="--", label=f"the goal's bound: {GOAL_T_ERR:g} s")
    ax.set_xlabel("time with torque error > 10 % on the way to 95 % of the envelope (s)")
    ax.set_ylabel("fraction of runs with at most that time")
    ax.set_ylim(0, 1.01)
    ax.grid(alpha=0.3)
    legend_above(ax, ncol=3)
    if not drawn:
        ax.text(0.5, 0.5, "no run has a time_err_to_95 (no request was judged)", transform=ax.transAxes,
                ha="center", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path, fmt)


def write_report(folder: Path, fmt=None) -> tuple[str, list[Path]]:
    """Write folder/report.md and the figures (``fmt``: an orchestrator.plots.FigureFormat, default
    PNG); return (the Markdown, figure paths)."""
    from cmgphysics.thresholds import INTERNAL_FRACTION, SETTLE_DEG, SINGULAR_M_REL, TORQUE_LOST

    from .columns import definitions_markdown
    folder = Path(folder)
    rows = load_runs(folder)
    stats = law_stats(rows)
    meta = {}
    if (folder / "sweep.json").is_file():
        try:
            meta = json.loads((folder / "sweep.json").read_text())
        except ValueError:
            meta = {}
    total = meta.get("runs")
    intro = [f"# Sweep report: {folder}", ""]
    if meta.get("sweep"):
        intro.append(f"Sweep `{meta['sweep']}`" + (f": {meta['description']}" if meta.get("description") else ""))
        intro.append("")
    intro.append(f"{len(rows)} run(s) in runs.csv" + (f" of {total}" if total else "") + ". "
                 f"A run meets an *internal singularity before saturation* when, at its first m_rel < {SINGULAR_M_REL} (m_rel = m / h_ref^3, h_ref the mean wheel momentum), "
                 f"u . h < {INTERNAL_FRACTION} x the envelope's extent along u, u the singular direction there; a run "
                 f"*stalled* when it never had m_rel < {SINGULAR_M_REL} and still missed the torque request by more than "
                 f"{TORQUE_LOST:.0%} at the stop time; fractions are of the runs that did not "
                 f"fail" + (f"; settling: attitude error within {SETTLE_DEG} deg to the end" if
                             any(s.closed_loop for s in stats) else "") + ".")
    table = markdown_table(stats)
    scores = scores_table(score_stats(rows))
    pairs = paired_goal(rows)
    scored = any(r.get("goal_met") is not None for r in rows)       # open loop: the benchmark's goal
    figures = ([goal_figure(rows, folder / "goal.png", fmt), error_time_figure(rows, folder / "error_time.png", fmt)]
               if scored else []) + [min_m_figure(rows, folder / "min_m_hist.png", fmt),
                                     h_envelope_figure(rows, folder / "h_vs_envelope.png", fmt)]
    slews = ""
    if any(switching_goal(r) is not None for r in rows):
        switching = paired(rows, switching_goal)
        slews += ("\n## Switching requests\n\nThe request is piecewise constant (distribution = "
                  "\"switching_unit_sphere\"); the constant request's goal is not judged (the Scores table's goal "
                  "and reach are empty) and these scores take its place (docs/sweeps.md, the switch_ columns).\n\n"
                  + switching_table(rows)
                  + ("\n### Paired comparisons of the switching goal\n\n" + paired_table(switching)
                     if switching else ""))
    if is_slew_sweep(rows):
        figures.insert(0, closed_loop_figure(rows, folder / "closed_loop.png", fmt))
        from cmgphysics.thresholds import ON_TIME_S
        completion, on_time = paired(rows, slew_completed), paired(rows, slew_on_time)
        slews += ("\n## Closed-loop slews\n\nA slew is *completed* when its attitude error is within "
                 f"{SETTLE_DEG} deg from some time to the stop time; its *settling delay* is its settling time "
                 "minus the same slew's with an ideal torque actuator (slew.ideal_settling_time), over the completed "
                 f"slews; *on time*: completed with a delay of at most {ON_TIME_S:g} s; the ratio bins are of "
                 "slew.momentum_ratio, the ideal actuator's peak momentum over the envelope.\n\n"
                 + closed_loop_table(rows)
                 + ("\n### Paired comparisons of completion\n\n" + paired_table(completion) if completion else "")
                 + ("\n### Paired comparisons of on time\n\n" + paired_table(on_time) if on_time else ""))
    text = ("\n".join(intro) + "\n\n" + table + slews + "\n## Scores\n\nFractions with their 95 % Wilson interval; "
            "encounter counts summed over the runs (a law that chatters across "
            f"m_rel = {SINGULAR_M_REL} counts one encounter per crossing; the fractions of runs do not).\n\n" + scores
            + ("\n## Paired comparisons of the goal\n\nRuns of two laws on the same draw; A-only: A met the goal "
               "and B did not; p: exact McNemar test (two-sided binomial test of the discordant pairs).\n\n"
               + paired_table(pairs) if pairs else "")
            + "\n" + "".join(f"![{p.stem}]({p.name})\n" for p in figures)
            + "\n## Columns of runs.csv\n\n" + definitions_markdown())
    (folder / "report.md").write_text(text)
    return table, figures
