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
    prefix = name + "["
    idx = [i for i, c in enumerate(columns) if c.startswith(prefix)]
    return data[:, idx] if idx else None


def geometry_of(model: str):
    """The geometry (cmgphysics.kinematics) a CmgArray model was built for, by its name (CmgArray: the
    default, CmgArray_roof6: roof6; fmus.base.split_model_name)."""
    from cmgphysics.kinematics import DEFAULT_GEOMETRY
    from fmus.base import split_model_name
    return split_model_name(model)[1] or DEFAULT_GEOMETRY


def envelope_array(applied: dict, cmg: str, model: str = "CmgArray"):
    """The CmgArray's geometry (the hardware) from its parameters, {instance.variable[i]: value}, and its
    model's name (geometry_of)."""
    import math

    geometry = geometry_of(model)
    hw = [float(applied[f"{cmg}.h_wheel[{i}]"]) for i in range(1, geometry.n + 1)]
    skew = applied.get(f"{cmg}.skew_angle")          # a fixed table (the box) has none
    return geometry.array(hw, None if skew is None else math.degrees(float(skew)))


def envelope_distance(fmu):
    """The envelope's distance along a ray for the scores of a run of the CmgArray FMU at ``fmu``
    (cmgphysics.envelope.radial_extent), compiled where that FMU ships cmgsim's kernels (kernels.c's
    envelope_ray, through orchestrator.fmi.shipped_kernels: the same t); None: fmu is None."""
    import functools

    from cmgphysics.envelope import radial_extent
    from fmus.kernels import EnvelopeKernels

    from .fmi import shipped_kernels
    lib = None if fmu is None else shipped_kernels(fmu)
    return radial_extent if lib is None else functools.partial(radial_extent, compiled=EnvelopeKernels(lib))


def score_run(columns: list[str], data: np.ndarray, applied: dict, models: dict, extent=None):
    """cmgphysics.scoring.score of a result (None without a CmgArray and a SteeringLaw, or no rows).

    Requested torque: the steering law's torque_cmd; delivered: the CmgArray's torque; the geometry
    and the failed masks are the CmgArray's.  ``extent``: the envelope's distance along a ray
    (envelope_distance), None: cmgphysics.envelope.radial_extent.
    """
    from cmgphysics.envelope import radial_extent
    from cmgphysics.scoring import score

    from .reference import roles
    r = roles(models)
    if "cmg" not in r or "steering" not in r or not len(data):
        return None
    cmg = r["cmg"]
    return score(data[:, 0], column(columns, data, f"{cmg}.gimbal_angle"),
                 column(columns, data, f"{r['steering']}.torque_cmd"), column(columns, data, f"{cmg}.torque"),
                 column(columns, data, f"{cmg}.h"), envelope_array(applied, cmg, models[cmg]),
                 column(columns, data, f"{cmg}.failed"), extent or radial_extent)


def inertia(applied: dict, craft: str) -> np.ndarray:
    """The Spacecraft instance's inertia I from its parameters."""
    return np.array([[float(applied[f"{craft}.I[{i},{j}]"]) for j in (1, 2, 3)] for i in (1, 2, 3)])


def momentum_balance(columns: list[str], data: np.ndarray, applied: dict, craft: str) -> dict:
    """The angular-momentum balance of the Spacecraft instance ``craft`` over the run, from its rows.

    cmgphysics.spacecraft.momentum_balance on H = I omega + h_cmg (each row's omega was computed from
    that row's h_cmg, so the pair is consistent under either master), q, and the FMU's own impulse_ext
    (integrated with the state by the same RK4 stages: a quadrature of the recorded points would add its
    own error, of order step^2).  ``momentum_drift``: the largest |H_I(t) - H_I(0) - impulse_ext(t)|,
    N.m.s; ``external_impulse``: |impulse_ext| at the end, N.m.s (0 without an external torque).
    """
    from cmgphysics.spacecraft import momentum_balance as balance
    q = column(columns, data, f"{craft}.q")
    H = column(columns, data, f"{craft}.omega") @ inertia(applied, craft).T + column(columns, data, f"{craft}.h_cmg")
    impulse = column(columns, data, f"{craft}.impulse_ext")
    impulse = np.zeros_like(H) if impulse is None else impulse - impulse[0]
    r = balance(q, H, impulse)
    return {"momentum_drift": float(np.max(np.linalg.norm(r, axis=1))),
            "external_impulse": float(np.linalg.norm(impulse[-1]))}


def saturation(scored, t: np.ndarray, h: np.ndarray) -> dict:
    """When the array saturated: ``saturation_time``, the start of the first singular encounter of the
    saturation class (cmgphysics.scoring: m_rel < SINGULAR_M_REL with the momentum at the envelope along
    the singular direction), and ``saturation_h``, |h| then, N.m.s; None for both if it never did."""
    k = next((i for i, e in enumerate(scored.encounters) if e.kind == "saturation"), None) if scored else None
    if k is None:
        return {"saturation_time": None, "saturation_h": None}
    t0 = scored.encounters[k].start
    return {"saturation_time": t0, "saturation_h": float(np.linalg.norm(h[int(np.searchsorted(t, t0))]))}
