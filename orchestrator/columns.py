"""The columns of a sweep's runs.csv, each defined once (name, unit, meaning): the rows, the report's
last section and the table in docs/sweeps.md are generated from this registry
(:func:`definitions_markdown`; ``cmgsim describe --columns-doc docs/sweeps.md`` rewrites the docs' block).

A row is: ``run_id``, ``draw``, ``law``; one column per varied scalar (:data:`VARIED`); with [slews]
the :data:`SLEW` columns; then the :data:`OUTCOME` columns.  Definitions name the thresholds of
:mod:`cmgphysics.thresholds` in braces; they are filled in when the text is generated.

Columns an earlier version wrote under another name are read under their present name
(:func:`present_names`, used by every reader of runs.csv): :data:`RENAMED`, and the copy of ``law``
that was written as a varied value ``<instance>.law`` when the law was varied, which is dropped.

This module imports nothing heavy (the command line builds its parser from the sweep module, which
takes the names from here).
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Column:
    name: str
    kind: str           #: "number" (empty when undefined), "integer" or "text"
    unit: str           #: "1" for a plain number, "-" for text and codes
    definition: str


#: the columns every row starts with
LEADING = (
    Column("run_id", "integer", "-", "the run's number: draw x (number of grid points) + grid index"),
    Column("draw", "integer", "-",
           "the random draw, 0 to runs - 1: runs of the same draw share every random value (and slew), so two "
           "grid points, e.g. two laws, are compared run by run"),
    Column("law", "integer", "-",
           "the steering law's code (cmgphysics.steering.LAWS): the SteeringLaw's `law`, varied or not"),
)

#: one column per scalar of each variable in [vary], in the sweep file's order (the law excepted: `law`)
VARIED = Column("<instance>.<variable>[i]", "number", "the variable's",
                "the value of one varied scalar in this run (a vector or matrix variable gives one column per "
                "element); its unit is the FMU variable's (`cmgsim describe`)")

#: the columns [slews] adds after the varied values (cmgphysics.slews; orchestrator.sweep)
SLEW = (
    Column("slew.axis[1]", "number", "1", "the slew's rotation axis (unit vector, body axes), x component"),
    Column("slew.axis[2]", "number", "1", "y component"),
    Column("slew.axis[3]", "number", "1", "z component"),
    Column("slew.angle_deg", "number", "deg", "the slew's angle"),
    Column("slew.momentum_ratio", "number", "1",
           "the ideal torque actuator's peak momentum on this slew over the envelope's distance along it "
           "(the largest momentum the array holds on that ray)"),
    Column("slew.scale", "number", "1", "the scale s applied to the Spacecraft's I, k and K to give that ratio"),
    Column("slew.ideal_settling_time", "number", "s",
           "the settling time of the same slew with an ideal torque actuator"),
)

OUTCOME = (
    Column("outcome", "text", "-",
           "`internal_singularity` if at the first singular point (m_rel < {SINGULAR_M_REL}) u . h < "
           "{INTERNAL_FRACTION} x the envelope's extent along u, `saturation` if at or beyond it; without a "
           "singular point `stalled` if the torque error e (see `t_first_err_gt_10pct`) exceeds {TORQUE_LOST} "
           "at the stop time (`t_lost_for_good` is then set), else `ok`; `failed: <message>` if the "
           "co-simulation failed"),
    Column("min_m", "number", "(N.m.s)^3",
           "minimum of the steering law's manipulability output m = sqrt(det J J^T) (eq. 4.3): not "
           "scale-free, compare min_m_rel"),
    Column("min_m_rel", "number", "1",
           "minimum of m_rel = m / h_ref^3, m of the CmgArray's working gimbals, h_ref its mean wheel "
           "momentum (= m for 1 N.m.s wheels)"),
    Column("t_first_singular", "number", "s", "first time m_rel < {SINGULAR_M_REL} (empty if never)"),
    Column("h_at_first_singular", "number", "N.m.s", "\\|h\\| there"),
    Column("hu_at_first_singular", "number", "N.m.s",
           "u . h there, u the singular direction (left singular vector of J's smallest singular value, "
           "u . h >= 0)"),
    Column("envelope_at_first_singular", "number", "N.m.s",
           "the saturation envelope's extent along u there, sum_i h_i \\|g_i x u\\| (working gimbals, "
           "shifted by the failed ones' momentum)"),
    Column("n_encounters", "number", "count",
           "singular encounters: maximal runs of consecutive points with m_rel < {SINGULAR_M_REL}"),
    Column("n_internal", "number", "count", "encounters whose class is not saturation"),
    Column("n_elliptic", "number", "count",
           "encounters classed elliptic at their minimum m_rel: not saturation, Q = N^T P N definite (eq. 3.7; "
           "N the null space of J's nearest rank-2 matrix, P = diag(u . h_i))"),
    Column("n_hyperbolic", "number", "count",
           "encounters classed hyperbolic: Q indefinite (escapable by null motion)"),
    Column("n_degenerate", "number", "count", "encounters classed degenerate: Q (nearly) singular"),
    Column("n_saturation", "number", "count",
           "encounters classed saturation: u . h >= {INTERNAL_FRACTION} x the envelope's extent along u"),
    Column("first_encounter_class", "text", "-", "class of the first encounter (empty if none)"),
    Column("time_in_singular", "number", "s",
           "total duration of the encounters (each from its first point to the first point after it, "
           "or to the end of the run)"),
    Column("trapped", "text", "-",
           "class of the encounter the run ends in (m_rel never rose above {SINGULAR_M_REL} again); "
           "empty if every encounter escaped"),
    Column("t_first_err_gt_10pct", "number", "s",
           "first time the torque error e = \\|delivered - requested\\| / \\|requested\\| exceeds "
           "{TORQUE_LOST} (empty if never; delivered = cmg.torque, requested = the steering law's "
           "torque_cmd; points with \\|requested\\| <= {REQUEST_FLOOR} x its largest are not judged)"),
    Column("time_err_gt_10pct_total", "number", "s",
           "time with e > {TORQUE_LOST} over the whole run (sum of the steps ending at such points)"),
    Column("torque_err_rms", "number", "1", "RMS of e over the points before the first saturation encounter"),
    Column("torque_err_peak", "number", "1", "largest e over the points before the first saturation encounter"),
    Column("time_err_gt_10pct", "number", "s",
           "time with e > {TORQUE_LOST} before the first saturation encounter (sum of steps)"),
    Column("t_lost_for_good", "number", "s",
           "the time from which e > {TORQUE_LOST} at every point to the end (empty if the run ends below)"),
    Column("envelope_reached", "number", "1",
           "largest reach = (h . r) / rho(r) before t_lost_for_good (the whole run if empty), r the unit "
           "request, rho(r) the envelope's distance from the origin along r (the largest momentum the array "
           "holds on that ray; cmgphysics.envelope.radial_extent); empty for a "
           "request of more than {MAX_REACH_DIRECTIONS} directions (closed loop) and for a switching request "
           "(its switch_ columns score it)"),
    Column("t_reach_95", "number", "s", "first time reach >= {GOAL_REACH} (empty if never, and for a switching "
           "request)"),
    Column("time_err_to_95", "number", "s",
           "time with e > {TORQUE_LOST} on the way to t_reach_95 (the steps ending at or before it); "
           "time_err_gt_10pct where the run never reaches {GOAL_REACH}; empty for a switching request"),
    Column("goal_met", "number", "1",
           "1 if t_reach_95 <= {GOAL_T_REACH} s and time_err_to_95 <= {GOAL_T_ERR} s (the steering benchmark's "
           "goal), else 0; empty where reach is not computed (a switching request: switch_goal_met)"),
    Column("max_h", "number", "N.m.s", "largest \\|h\\|"),
    Column("max_h_frac", "number", "1", "that \\|h\\| over the envelope's distance from the origin along h "
           "(the largest momentum the array holds on that ray)"),
    Column("final_att_error", "number", "rad", "closed loop: attitude error at the stop time"),
    Column("settling_time", "number", "s",
           "closed loop: first time after which the attitude error stays within {SETTLE_DEG} deg to the end "
           "(0 if never outside, empty if not settled)"),
    Column("settling_delay", "number", "s",
           "closed-loop random slews ([slews]): settling_time minus slew.ideal_settling_time (empty if either "
           "has not settled)"),
    Column("wall_time_s", "number", "s", "wall time of the run in its worker (FMU unpacking included)"),
)

#: the varied columns of a [vary] variable with distribution = "switching_unit_sphere" (in place of its
#: elements), S_max = max(segments) wide whatever a run's S (orchestrator.run_list)
SWITCH_DRAW = (
    Column("<input>.segments", "number", "count",
           "switching_unit_sphere: the number S of constant segments of this run's request"),
    Column("<input>.t_switch[j]", "number", "s",
           "the time segment j + 1 starts, j = 1 to max(segments) - 1 (empty for j >= S); the request "
           "changes at the first communication point at or after it"),
    Column("<input>.direction[k,i]", "number", "1",
           "element i (1 to 3) of segment k's unit request, k = 1 to max(segments) (empty for k > S)"),
)

#: what the switch_ columns start with (SWITCH)
SWITCH_PREFIX = "switch_"
#: the scores a switching request adds after the outcome columns (cmgphysics.scoring.switching_score),
#: in a sweep with a switching_unit_sphere variable only; the [k] ones S_max wide, empty for k > S
SWITCH = (
    Column("switch_err_time[k]", "number", "s",
           "segment k (the points with its request): time with e > {TORQUE_LOST} (the steps ending at its "
           "points) before the first saturation encounter that starts in it, leaving out the points inside one "
           "that began earlier"),
    Column("switch_reach[k]", "number", "1",
           "(h . r_k) / rho(r_k) at segment k's end (the next segment's first point; the run's last for the "
           "last segment), r_k its unit request, rho(r_k) the envelope's distance from the origin along r_k "
           "(as for envelope_reached)"),
    Column("switch_reach_ideal[k]", "number", "1",
           "the reach an exact torque would have given at that end from where the segment started, stopped "
           "at the envelope: (h(start) . r_k + min(\\|request\\| x the segment's duration, d_k)) / rho(r_k), d_k "
           "the envelope's distance from h(start) along r_k"),
    Column("switch_err_time_total", "number", "s",
           "the sum of switch_err_time[k] over the segments (time_err_gt_10pct where no saturation "
           "encounter occurs)"),
    Column("switch_err_time_worst", "number", "s", "the largest switch_err_time[k]"),
    Column("switch_reach_last", "number", "1", "switch_reach of the last segment"),
    Column("switch_shortfall", "number", "1",
           "switch_reach_ideal - switch_reach of the last segment: how far short of the exact torque's end "
           "(stopped at the envelope) the run ended, in envelope extents along the last request"),
    Column("switch_goal_met", "number", "1",
           "1 if switch_err_time_total <= {GOAL_T_ERR} s and switch_shortfall <= 1 - {GOAL_REACH} (the "
           "switching goal), else 0"),
)

#: every column defined here, in a row's order (VARIED stands for the varied values)
COLUMNS = (*LEADING, VARIED, *SWITCH_DRAW, *SLEW, *OUTCOME, *SWITCH)
LEADING_COLUMNS = [c.name for c in LEADING]
SLEW_COLUMNS = tuple(c.name for c in SLEW)
OUTCOME_COLUMNS = [c.name for c in OUTCOME]
NUMERIC = tuple(c.name for c in OUTCOME if c.kind == "number")


def switch_draw_names(key: str, segments: int) -> list[str]:
    """The SWITCH_DRAW columns of switching variable ``key`` (instance.input) up to ``segments`` segments."""
    return ([f"{key}.segments"] + [f"{key}.t_switch[{j}]" for j in range(1, segments)]
            + [f"{key}.direction[{k},{i}]" for k in range(1, segments + 1) for i in (1, 2, 3)])


def switch_score_names(segments: int) -> list[str]:
    """The SWITCH columns of a sweep whose request has up to ``segments`` segments, in a row's order."""
    per = [c.name[:-3] for c in SWITCH if c.name.endswith("[k]")]
    return ([f"{name}[{k}]" for name in per for k in range(1, segments + 1)]
            + [c.name for c in SWITCH if not c.name.endswith("[k]")])


def is_score(name: str) -> bool:
    """A column of the run's outcome (OUTCOME or SWITCH), not of what it was given."""
    return name in OUTCOME_COLUMNS or name.startswith(SWITCH_PREFIX)

#: columns an earlier version wrote, by their present names (present_names reads them so)
RENAMED = {"t_torque_lost": "t_first_err_gt_10pct", "torque_lost_time": "time_err_gt_10pct_total"}
#: an earlier version also wrote a varied law as a varied value <instance>.law, a copy of `law`
REPEATED_LAW = ".law"


def present_names(header: list[str]) -> list[str | None]:
    """Each column of a runs.csv header under its present name (RENAMED); None for a copy of `law` that
    an earlier version wrote as the varied value <instance>.law (present rows do not repeat it)."""
    return [None if name.endswith(REPEATED_LAW) and "law" in header else RENAMED.get(name, name)
            for name in header]


def definitions() -> dict[str, tuple[str, str]]:
    """{column: (unit, definition)} with the thresholds filled in."""
    from cmgphysics import scoring, thresholds
    values = {k: getattr(thresholds, k) for k in dir(thresholds) if k.isupper()}
    values["MAX_REACH_DIRECTIONS"] = scoring.MAX_REACH_DIRECTIONS
    old = {new: name for name, new in RENAMED.items()}
    return {c.name: (c.unit, c.definition.format(**values)
                     + (f"; a column `{old[c.name]}` is read as this one" if c.name in old else ""))
            for c in COLUMNS}


#: the generated block of a Markdown page (docs/sweeps.md) that holds definitions_markdown()
DOC_START = "<!-- runs-csv-columns:start (generated by `cmgsim describe --columns-doc docs/sweeps.md`) -->"
DOC_END = "<!-- runs-csv-columns:end -->"


def definitions_markdown() -> str:
    """The columns as a Markdown table (column, unit, definition)."""
    return "| column | unit | definition |\n|---|---|---|\n" + "".join(
        f"| `{name}` | {unit} | {text} |\n" for name, (unit, text) in definitions().items())
