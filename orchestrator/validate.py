"""`cmgsim validate`: fmpy's validator plus a short standalone run of each FMU."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Check:
    fmu: str
    variables: int
    problems: list
    result: str
    ok: bool


def _gimbals(md) -> int:
    """The number of gimbals of a CmgArray or SteeringLaw FMU (its failed[i] inputs), from its model description."""
    return sum(v.name.startswith("failed[") for v in md.modelVariables)


def _const_input(values: dict, n: int) -> np.ndarray:
    """fmpy's input table holding every value constant; the FMUs' n failed[i] inputs are given too, as
    working gimbals (fmpy warns about each input the table leaves out)."""
    values = {**values, **_vec("failed", [False] * n)}
    names = list(values)
    row = tuple(values[n] if isinstance(values[n], bool) else float(values[n]) for n in names)
    types = [(n, bool if isinstance(values[n], bool) else float) for n in names]
    return np.array([(0.0,) + row, (1e9,) + row], dtype=[("time", float)] + types)


def _vec(name, values):
    return {f"{name}[{i + 1}]": v for i, v in enumerate(values)}


def _cols(res, name, n):
    return np.column_stack([res[f"{name}[{i}]"] for i in range(1, n + 1)])


def _run_cmg(path: Path, md) -> tuple[str, bool]:
    from fmpy import simulate_fmu
    n = _gimbals(md)
    rate = np.resize([0.3, -0.2, 0.1, 0.25], n)
    res = simulate_fmu(str(path), stop_time=1.0, step_size=0.01, input=_const_input(_vec("gimbal_rate_cmd", rate), n),
                       output=[f"gimbal_angle[{i}]" for i in range(1, n + 1)])
    err = float(np.max(np.abs(_cols(res, "gimbal_angle", n) - np.outer(res["time"], rate))))
    return f"constant rate: max gimbal angle error {err:.1e} rad", err < 1e-12


def _run_steering(path: Path, md) -> tuple[str, bool]:
    from fmpy import simulate_fmu
    n = _gimbals(md)
    tau, sigma = np.array([0.3, -0.2, 0.25]), np.resize([0.4, -0.9, 1.3, 0.2], n)
    res = simulate_fmu(str(path), stop_time=0.1, step_size=0.01, start_values={"law": 0},   # exact, any n
                       input=_const_input({**_vec("torque_cmd", tau), **_vec("gimbal_angle", sigma)}, n),
                       output=[f"torque_out[{i}]" for i in range(1, 4)])
    err = float(np.max(np.abs(_cols(res, "torque_out", 3) - tau)))
    return f"law 0 away from singularity: |torque_out - torque_cmd| {err:.1e} N.m", err < 1e-9


def _run_spacecraft(path: Path, md) -> tuple[str, bool]:
    from fmpy import simulate_fmu
    res = simulate_fmu(str(path), stop_time=10.0, step_size=0.1, start_values=_vec("omega0", [0.1, -0.05, 0.2]),
                       output=[f"omega[{i}]" for i in range(1, 4)])
    w = _cols(res, "omega", 3)
    start = {v.name: v.start for v in md.modelVariables}
    I = np.array([[float(start[f"I[{i},{j}]"]) for j in (1, 2, 3)] for i in (1, 2, 3)])   # the FMU's default
    H = np.linalg.norm(w @ I, axis=1)
    drift = float(np.max(np.abs(H - H[0])) / H[0])
    return f"coasting 10 s: relative |I omega| drift {drift:.1e}", drift < 1e-9


RUNS = {"CmgArray": _run_cmg, "SteeringLaw": _run_steering, "Spacecraft": _run_spacecraft}


def validate_all(paths: dict[str, Path]) -> list[Check]:
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu
    checks = []
    for model, path in paths.items():
        problems = validate_fmu(str(path))
        md = read_model_description(str(path))
        from .reference import base_model
        try:
            result, ok = RUNS[base_model(model)](path, md)
        except Exception as exc:   # report, do not crash the table
            result, ok = f"simulation failed: {exc}", False
        checks.append(Check(model, len(md.modelVariables), problems, result, ok and not problems))
    return checks


def format_table(checks: list[Check]) -> str:
    rows = [("FMU", "variables", "problems", "result")]
    rows += [(c.fmu, str(c.variables), str(len(c.problems)), ("ok   " if c.ok else "FAIL ") + c.result) for c in checks]
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    lines = ["  ".join(r[i].ljust(widths[i]) if i < 3 else r[i] for i in range(4)) for r in rows]
    for c in checks:
        lines += [f"  {c.fmu}: {p}" for p in c.problems]
    return "\n".join(lines)
