"""The result of a co-simulation as a table: result.csv's columns by name, and what the physics
core reads from them (the array's geometry, the scores).

One home for these facts, read by the run's summary, the sweep's outcome columns and the figures.
"""
from __future__ import annotations

import numpy as np


def column(columns: list[str], data: np.ndarray, name: str) -> np.ndarray | None:
    """One column of the result by name, or a stacked vector for a base name (``cmg.h``)."""
    if name in columns:
        return data[:, columns.index(name)]
    idx = [i for i, c in enumerate(columns) if c.startswith(name + "[")]
    return data[:, idx] if idx else None


def envelope_array(applied: dict, cmg: str, model: str = "CmgArray"):
    """The CmgArray's geometry (the hardware) from its parameters, {instance.variable[i]: value}, and its
    model's name (CmgArray, CmgArray_roof6: the geometry it was built for, fmus.base.split_model_name)."""
    import math

    from cmgphysics.kinematics import DEFAULT_GEOMETRY
    from fmus.base import split_model_name
    geometry = split_model_name(model)[1] or DEFAULT_GEOMETRY
    hw = [float(applied[f"{cmg}.h_wheel[{i}]"]) for i in range(1, geometry.n + 1)]
    skew = applied.get(f"{cmg}.skew_angle")          # a fixed table (the box) has none
    return geometry.array(hw, None if skew is None else math.degrees(float(skew)))


def score_run(columns: list[str], data: np.ndarray, applied: dict, models: dict):
    """cmgphysics.scoring.score of a result (None without a CmgArray and a SteeringLaw, or no rows).

    Requested torque: the steering law's torque_cmd; delivered: the CmgArray's torque; the geometry
    and the failed masks are the CmgArray's.
    """
    from cmgphysics.scoring import score

    from .reference import roles
    r = roles(models)
    if "cmg" not in r or "steering" not in r or not len(data):
        return None
    cmg = r["cmg"]
    return score(data[:, 0], column(columns, data, f"{cmg}.gimbal_angle"),
                 column(columns, data, f"{r['steering']}.torque_cmd"), column(columns, data, f"{cmg}.torque"),
                 column(columns, data, f"{cmg}.h"), envelope_array(applied, cmg, models[cmg]),
                 column(columns, data, f"{cmg}.failed"))
