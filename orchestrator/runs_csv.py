"""runs.csv, a sweep's table of rows: one row per finished run, appended as runs finish.

Rows are written whole and flushed one at a time, so an interruption loses no finished run; a last line
cut off mid-write is ignored when read and dropped when the file is appended to again (that run is run
again).  Floats are written with repr, so every value round-trips exactly.

Columns are read under their present names (:func:`orchestrator.columns.present_names`): a runs.csv
written by an earlier version reads as today's, and appending to one (``cmgsim sweep --resume``)
rewrites it under today's names first.
"""
from __future__ import annotations

import csv
import os
from pathlib import Path


def _cell(x) -> str:
    """A value as runs.csv writes it: empty for None, floats with repr (exact)."""
    if x is None:
        return ""
    if isinstance(x, float):
        return repr(x)
    return str(x)


def _whole_lines(text: str) -> str:
    """text up to and with its last newline: a last line cut off mid-write dropped."""
    return text[: text.rfind("\n") + 1]


def read_rows(path) -> tuple[list[str], list[dict]]:
    """(header, rows as {column: text}) of a runs.csv under the present column names; a last line cut
    off mid-write is ignored."""
    from .columns import present_names
    lines = list(csv.reader(_whole_lines(Path(path).read_text(encoding="utf-8")).splitlines()))
    if not lines:
        return [], []
    names = present_names(lines[0])
    header, rows = [n for n in names if n is not None], []
    for line in lines[1:]:
        if len(line) == len(names):
            rows.append({n: x for n, x in zip(names, line) if n is not None})
    return header, rows


def _written_header(path: Path) -> list[str]:
    with open(path, newline="", encoding="utf-8") as fh:
        return next(csv.reader(fh), [])


class RowWriter:
    """Appends rows to runs.csv, one flush per row, so an interruption loses no finished run."""

    def __init__(self, path: Path, columns: list[str]):
        self.columns = columns
        new = not path.is_file() or path.stat().st_size == 0
        if not new and _written_header(path) != columns:
            header, rows = read_rows(path)        # an earlier version's names: rewrite under today's
            if header != columns:
                raise ValueError(f"{path}: its columns {header} are not {columns}")
            replace_rows(path, header, rows)
        if not new:
            text = path.read_text(encoding="utf-8")
            whole = _whole_lines(text)
            if whole != text:                      # a row cut off mid-write: drop it (it is run again)
                with open(path, "r+", encoding="utf-8") as fh:
                    fh.truncate(len(whole.encode("utf-8")))
        self.fh = open(path, "a", newline="", encoding="utf-8")
        self.writer = csv.writer(self.fh, lineterminator="\n")
        if new:
            self.writer.writerow(columns)
            self.fh.flush()

    def write(self, row: dict):
        self.writer.writerow([_cell(row.get(c)) for c in self.columns])
        self.fh.flush()

    def close(self):
        self.fh.close()


def replace_rows(path: Path, header: list[str], rows: list[dict]):
    """Rewrite runs.csv with only these rows (as read by read_rows), atomically."""
    tmp = Path(path).with_suffix(".csv.tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(header)
        w.writerows([r[c] for c in header] for r in rows)
    os.replace(tmp, path)
