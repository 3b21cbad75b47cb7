"""The rows of result.csv: one consistent point of a co-simulation per communication point.

Columns: time, then every input and output of every instance in modelDescription
order, then (Gauss-Seidel only) the applied inputs.  Each row is one consistent
point: the outputs at the master's time and the input values they were computed
from.  Under Jacobi a connected input is therefore the value its FMU held over the
step that ended now (its source's output one step earlier): the outputs read after
that step were computed from it.  Under Gauss-Seidel the inputs were set from
their sources before the outputs were read, so a connected input equals its
source's output in the same row; the value its FMU stepped with over the step that
ended now (set part-way through the step, from outputs some FMUs had already
advanced) is column applied:<instance.input>, NaN in the first row.

Every row of every column is made (the run's summary, scores and figures read them all); result.csv
holds the columns the scenario's [output] variables choose (``header``), in the rows its interval
chooses (``writes``): the first, every interval after it and the last.
"""
from __future__ import annotations

import functools
import operator
from fnmatch import fnmatchcase

import numpy as np

from .master import CoSimulation
from .scenario import ScenarioError, rows_every


def matches(column: str, pattern: str) -> bool:
    """Whether a column of result.csv (``cmg.gimbal_angle[1]``, ``applied:steering.torque_cmd[2]``) is
    chosen by an [output] variables pattern: ``*`` and ``?`` are wildcards, brackets are literal; a
    vector's elements by its base name (``cmg.gimbal_angle``), an applied input with its input."""
    name = column.removeprefix("applied:")
    glob = pattern.replace("[", "[[]")
    return any(fnmatchcase(x, glob) for x in (column, name, name.split("[")[0]))


def chosen_columns(sim: CoSimulation, columns: list[str]) -> list[int]:
    """The positions in ``columns`` of result.csv's columns: time, then those some pattern of the
    scenario's [output] variables (or --variables) matches, in the order of ``columns``.

    A pattern that matches nothing is a ScenarioError naming it and the variables there are.
    """
    scen = sim.scen
    chosen = set()
    for pattern in scen.variables:
        hit = _matching(pattern, tuple(columns))
        if not hit:
            bases = ", ".join(dict.fromkeys(c.removeprefix("applied:").split("[")[0] for c in columns[1:]))
            why = f"{pattern!r} matches no input or output; the variables are {bases}"
            if "variables" in scen.given:
                raise ScenarioError(f"{scen.given['variables']} {why}")
            raise scen.error(f"[output] variables: {why}", pattern)
        chosen |= hit
    return [0] + sorted(chosen)


@functools.lru_cache(maxsize=256)
def _matching(pattern: str, columns: tuple[str, ...]) -> frozenset[int]:
    """The positions of the columns but time that a pattern chooses, worked out once per pattern and columns
    (a sweep's runs have the same)."""
    return frozenset(k for k, c in enumerate(columns) if k and matches(c, pattern))


class Recorder:
    """Rows of a CoSimulation: ``columns`` (every one) and, at each communication point, ``values()``, the
    row's distinct values, which ``row_of`` puts in the order of the columns (``distinct``: each column's
    position among them); result.csv's ``header`` (the chosen columns), the points it holds (``writes``)
    and their text (``text``, a RowText)."""

    def __init__(self, sim: CoSimulation):
        self.sim = sim
        self.columns = ["time"] + [f"{i.name}.{n}" for i in sim.instances.values()
                                   for n in i.names("input") + i.names("output")]
        self.columns += [f"applied:{i}.{n}" for i, n in sim.applied_inputs]
        self.recorded = chosen_columns(sim, self.columns)        #: positions of result.csv's columns
        self.header = [self.columns[k] for k in self.recorded]
        self.every = rows_every(sim.scen)           #: communication steps from one row of result.csv to the next
        self._plan = self._row_plan()
        self.distinct = self._plan[0]       #: each column's position among a row's values
        self.width = 1 + len(sim.latest) + sum(map(len, self._plan[1:])) + len(sim.stepped_with)  #: values a row has
        self._pick = operator.itemgetter(*self.distinct)     # a row's numbers from its distinct values
        self.text = RowText(self.recorded, len(self.columns), self.distinct, _row_kernels(sim))

    def writes(self, k: int, last: int) -> bool:
        """Whether communication point k of 0..last is a row of result.csv: the first, the last and every
        ``every``-th."""
        return k % self.every == 0 or k == last

    def _row_plan(self):
        """The distinct values of a row (time, the latest outputs, the constant and the varying input
        signals, the inputs held, the applied inputs) and, for each column, its position among them."""
        sim = self.sim
        cols, consts, varying, held = [], [], [], []
        for inst in sim.instances.values():
            for i, n in enumerate(inst.names("input")):
                key = (inst.name, n)
                if key in sim.links and sim.scen.master == "jacobi":
                    cols.append(("held", len(held)))
                    held.append((inst, i))
                elif key in sim.links:
                    cols.append(("latest", sim.index[sim.links[key]]))
                elif sim.signals[key].time.size == 1:
                    cols.append(("const", len(consts)))
                    consts.append(float(sim.signals[key].at(0.0)))
                else:
                    cols.append(("signal", len(varying)))
                    varying.append(sim.signals[key])
            cols.extend(("latest", sim.index[(inst.name, n)]) for n in inst.names("output"))
        cols.extend(("applied", k) for k in range(len(sim.stepped_with)))
        offset = {"latest": 1, "const": 1 + len(sim.latest)}
        offset["signal"] = offset["const"] + len(consts)
        offset["held"] = offset["signal"] + len(varying)
        offset["applied"] = offset["held"] + len(held)
        return [0] + [offset[kind] + i for kind, i in cols], consts, varying, held

    def values(self) -> list[float]:
        """Now as a row's distinct values (``row_of`` gives the row; a run keeps these, which cost less)."""
        sim = self.sim
        _, consts, varying, held = self._plan
        t = float(sim.t)
        values = [t, *sim.latest, *consts]
        if varying:         # (an empty comprehension costs a call at every step)
            values += [float(sig.at(t)) for sig in varying]
        if held:
            values += [float(inst.sent[i]) for inst, i in held]
        values += sim.stepped_with
        return values

    def row_of(self, values) -> tuple[float, ...]:
        """The row of a row's values: its numbers, in the order of ``columns`` (``text`` makes result.csv's lines)."""
        return self._pick(values)


def _row_kernels(sim: CoSimulation):
    """The compiled kernels that format result.csv's numbers (kernels.c's cmgsim_format_rows) from the first
    FMU of the run that ships them (orchestrator.fmi.shipped_kernels), or None."""
    from .fmi import shipped_kernels
    for inst in sim.instances.values():
        try:
            lib = shipped_kernels(inst.path)
        except (OSError, ValueError):       # not a zip cmgsim can read: its FMU loading says why, elsewhere
            lib = None
        if lib is not None and hasattr(lib, "cmgsim_format_rows"):
            return lib
    return None


class RowText:
    """The lines of result.csv for rows of numbers: the ``recorded`` columns, each number as Python's repr
    writes it (the shortest decimal that reads back as the same double: an exact round trip), comma
    separated, one line per row.

    Compiled where the run's FMUs ship cmgsim's kernels (kernels.c's cmgsim_format_rows, which writes
    repr's text, tests/orchestrator/test_output.py): a batch of rows in one call, each value formatted
    once and copied where it comes again (a constant input, a held input that was its source's output
    the row before).  Else in Python, formatting each distinct value of a row once (``distinct``: the
    position of each column's value among a row's distinct values; a connected input repeats its source
    output).
    """

    def __init__(self, recorded: list[int], width: int, distinct: list[int], lib=None):
        self.recorded, self.width, self.lib = recorded, width, lib
        shown = list(dict.fromkeys(distinct[k] for k in recorded))
        first = {}
        for k in recorded:
            first.setdefault(distinct[k], k)
        self._shown = [first[v] for v in shown]          # a column that shows each distinct value
        at = {v: j for j, v in enumerate(shown)}
        self._shown_at = [at[distinct[k]] for k in recorded]
        if lib is not None:
            import ctypes
            lib.cmgsim_format_rows.restype = ctypes.c_long
            self._cache = ctypes.create_string_buffer(lib.cmgsim_format_setup())
            self._chosen = (ctypes.c_long * len(recorded))(*recorded)
            self._out = ctypes.create_string_buffer(0)

    @property
    def compiled(self) -> bool:
        return self.lib is not None

    def lines(self, rows) -> bytes:
        """The lines of result.csv of rows of numbers (all columns, as Recorder.row gives them), as bytes."""
        if self.lib is None:
            shown, at = self._shown, self._shown_at
            out = []
            for row in rows:
                text = [repr(row[k]) for k in shown]
                out.append(",".join([text[j] for j in at]) + "\n")
            return "".join(out).encode()
        import ctypes
        batch = np.array(rows, dtype=np.float64).reshape(len(rows), self.width)
        n = len(batch)
        need = n * len(self.recorded) * 25           # kernels.c: NUMBER_CHARS + 1 per number
        if len(self._out) < need:
            self._out = ctypes.create_string_buffer(need)
        size = self.lib.cmgsim_format_rows(
            batch.ctypes.data_as(ctypes.c_void_p), ctypes.c_long(n), ctypes.c_long(self.width), self._chosen,
            ctypes.c_long(len(self.recorded)), self._out, ctypes.c_long(len(self._out)), self._cache)
        if size < 0:
            raise RuntimeError("cmgsim_format_rows: the output buffer is too small")
        return ctypes.string_at(self._out, size)
