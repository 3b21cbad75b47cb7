"""The runs a sweep file defines: the random draws, the designed [slews] and the run list.

Every draw is made up front, fixed by (seed, variable, draw index); the rules are in the
reproducibility part of :mod:`orchestrator.sweep`'s docstring.
"""
from __future__ import annotations

import zlib
from pathlib import Path

from .sweep_file import ARRAY_KEY, SLEW_COLUMNS, SWITCHING, Sweep, Variable, read_sweep


def load_sweep(path, fmu_dir="build/fmus", rebuild: bool = True) -> Sweep:
    """Read and check a sweep file (sweep_file.read_sweep), then put draw 0 of every grid point through
    the master's own checks (element counts, types, the experiment), so that a run the file defines
    cannot be refused once the sweep runs.

    ``rebuild``: False checks against the FMUs in fmu_dir as they are (a sweep's snapshot).
    Raises SweepError (file:line: message) before anything runs.
    """
    from .wiring import Wiring
    from .scenario import ScenarioError, prepare_scenario

    sw = read_sweep(path, fmu_dir, rebuild)
    draws = _draws(sw)
    for g, point in enumerate(sw.grid_points):
        spec = _spec(sw, g, point, 0, draws, None)
        try:
            trial = prepare_scenario(sw.scenario, sw.experiment.get("step"), sw.experiment.get("master"),
                                     sw.experiment.get("stop_time"), spec["inputs"])
            trial.given = {key: f"[experiment] {key} =" for key in trial.given}    # from this file
            Wiring(trial, Path(fmu_dir), spec["overrides"])      # checks the experiment too
        except ScenarioError as exc:
            raise sw.error(f"run {spec['run_id']} ({', '.join(f'{v.key} = {x}' for v, x in zip(sw.grid, point))}"
                           f"): {exc}") from None
    return sw


def _zero_momentum_draws(sw: Sweep, v: Variable) -> np.ndarray:
    """(runs, n) gimbal angles of zero momentum (the module docstring)."""
    import numpy as np
    from cmgphysics.kinematics import zero_momentum_angles

    from .results import envelope_array
    array = envelope_array(v.spec["geometry"], v.key.split(".")[0], v.spec["model"])
    out = np.empty((sw.runs, v.n))
    for r in range(sw.runs):
        rng = np.random.default_rng([sw.seed, zlib.crc32(v.key.encode("utf-8")), r])
        for _ in range(100):
            sigma = zero_momentum_angles(array, rng.uniform(-np.pi, np.pi, v.n))
            if sigma is not None:
                break
        else:
            raise sw.error(f"[vary] {v.key!r}: no configuration of zero momentum found from 100 starts "
                           f"(draw {r}); is the array able to cancel its momentum?", v.key)
        out[r] = sigma
    return out


def switching_request(rng, segments: list[int], duration: float, min_segment: float):
    """One piecewise-constant unit request from ``rng``, in this order: the number of segments S (one of
    ``segments``, each entry equally likely), the S - 1 switch times after the start (S - 1 uniforms on
    [0, duration - S x min_segment], sorted, the j-th plus j x min_segment: the segment lengths are
    min_segment plus (duration - S x min_segment) times a uniform point of the simplex), and the S
    directions (standard normals, normalized: uniform on the sphere).  Returns (S, switch times (S - 1,),
    directions (S, 3))."""
    import numpy as np
    S = int(segments[rng.integers(len(segments))])
    free = max(duration - S * min_segment, 0.0)
    times = np.sort(rng.uniform(0.0, free, size=S - 1)) + min_segment * np.arange(1, S)
    dirs = rng.standard_normal(size=(S, 3))
    return S, times, dirs / np.linalg.norm(dirs, axis=1, keepdims=True)


def _switching_draws(sw: Sweep, v: Variable) -> list[tuple]:
    """Per draw r, switching_request from its own stream default_rng([seed, crc32(key), r])."""
    import numpy as np
    s = v.spec
    return [switching_request(np.random.default_rng([sw.seed, zlib.crc32(v.key.encode("utf-8")), r]),
                              s["segments"], s["duration"], s["min_segment"]) for r in range(sw.runs)]


def switching_values(v: Variable, draw: tuple) -> tuple[dict, dict]:
    """({column: value} of the switching variable's SWITCH_DRAW columns, empty past the run's S; the
    input's piecewise-constant table {time, values}) of one draw."""
    S, times, dirs = draw
    most = v.spec["max_segments"]
    cells = [float(S)] + [float(x) for x in times] + [None] * (most - S)
    cells += [float(x) for x in dirs.ravel()] + [None] * (3 * (most - S))
    start = v.spec["start"]
    return dict(zip(v.names, cells)), {"time": [start, *(start + float(x) for x in times)],
                                      "values": dirs.tolist(), "interpolation": "previous"}


def designed_slews(sw: Sweep) -> dict:
    """{"columns": (runs, 7) the SLEW_COLUMNS values, "overrides": per draw the Spacecraft settings}
    of [slews] (module docstring), designed once per Sweep."""
    if sw.slew_draws is not None:
        return sw.slew_draws
    import numpy as np
    from cmgphysics.slews import design_slews

    from .results import envelope_array
    s = sw.slews
    def rng(name: str):
        return np.random.default_rng([sw.seed, zlib.crc32(name.encode("utf-8"))])
    axes = rng("slews.axis").standard_normal(size=(sw.runs, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = rng("slews.angle_deg").uniform(*s["angle_deg"], size=sw.runs)
    ratios = rng("slews.momentum_ratio").uniform(*s["momentum_ratio"], size=sw.runs)
    I, K = np.reshape(s["I"], (3, 3)), np.asarray(s["K"])
    slews = design_slews(envelope_array(s["geometry"], s["cmg"], s["model"]), I, s["k"][0], K, s["q_target"], axes,
                         np.radians(angles), ratios, s["step"], s["duration"])
    sc = s["spacecraft"]
    sw.slew_draws = {
        "columns": [[*a, x, r, d.scale, d.ideal_settling_time] for a, x, r, d in zip(axes.tolist(), angles.tolist(),
                                                                                   ratios.tolist(), slews)],
        "overrides": [[(f"{sc}.q0", d.q0.tolist()), (f"{sc}.I", (d.scale * I).tolist()),
                       (f"{sc}.k", d.scale * s["k"][0]), (f"{sc}.K", (d.scale * K).tolist())] for d in slews]}
    return sw.slew_draws


def _draws(sw: Sweep) -> dict[str, np.ndarray]:
    """{variable key: array (runs, n)} of every random variable, fixed by (seed, key, draw index); a
    switching variable's: a list of switching_request per draw."""
    import numpy as np
    out = {}
    for v in sw.random:
        rng = np.random.default_rng([sw.seed, zlib.crc32(v.key.encode("utf-8"))])
        shape = (sw.runs, v.n)
        s = v.spec
        if v.how == "uniform":
            x = rng.uniform(s["low"], s["high"], size=shape)
        elif v.how == "normal":
            x = rng.normal(s["mean"], s["std"], size=shape)
        elif v.how in ("unit_sphere", "random_attitude"):
            x = rng.standard_normal(size=shape)
            x /= np.linalg.norm(x, axis=1, keepdims=True)
            if v.how == "random_attitude":        # q and -q are one attitude: keep q[1] >= 0
                x *= np.where(x[:, :1] < 0, -1.0, 1.0)
        elif v.how == "zero_momentum":
            x = _zero_momentum_draws(sw, v)
        elif v.how == SWITCHING:
            x = _switching_draws(sw, v)
        else:   # choice
            x = np.array(s["values"], dtype=object)[rng.integers(len(s["values"]), size=sw.runs)]
            x = np.array([list(r) for r in x], dtype=object)
        out[v.key] = x
    return out


def _spec(sw: Sweep, g: int, point: tuple, r: int, draws: dict, content) -> dict:
    values, overrides, inputs = {}, list(sw.parameters.items()), dict(sw.inputs)
    chosen = dict(zip((v.key for v in sw.grid), point))
    for v in sw.vary:
        if v.how == SWITCHING:
            cells, inputs[v.key] = switching_values(v, draws[v.key][r])
            values.update(cells)
            continue
        vals = v.typed(chosen[v.key] if v.how == "grid" else draws[v.key][r])
        values.update(zip(v.names, vals))
        value = vals[0] if len(vals) == 1 and "[" not in v.names[0] else vals
        if v.target == "parameter":
            overrides.append((v.key, value))
        else:
            inputs[v.key] = value
    if sw.slews:
        slews = designed_slews(sw)
        values.update(zip(SLEW_COLUMNS, slews["columns"][r]))
        overrides += slews["overrides"][r]
    law = next((val for k, val in overrides if k == sw.law_key), sw.base_law)
    return {"run_id": r * len(sw.grid_points) + g, "draw": r, "law": int(law), "values": values,
            "scenario": None if content is None else content.scenario,    # (None: load_sweep's trial)
            "fmus": None if content is None else content.array_fmus.get(chosen.get(ARRAY_KEY), content.fmus),
            "overrides": overrides, "inputs": inputs,
            "step": sw.experiment.get("step"), "stop_time": sw.experiment.get("stop_time"),
            "master": sw.experiment.get("master"),
            **({"switch_segments": sw.switching.spec["max_segments"]} if sw.switching else {})}


def run_specs(sw: Sweep, content) -> list[dict]:
    """Every run of the sweep, in run_id order; its files (scenario, FMUs) are named by their digests
    in ``content`` (:func:`orchestrator.content.sweep_content`), so that a spec is small and means the
    same on any machine: its varied values, parameter settings, inputs and experiment fields."""
    draws, points = _draws(sw), sw.grid_points
    specs = [_spec(sw, g, p, r, draws, content) for r in range(sw.runs) for g, p in enumerate(points)]
    assert [s["run_id"] for s in specs] == list(range(len(specs)))
    return specs
