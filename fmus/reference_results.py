"""Reference results of the three FMUs, laid out as the FMI cross-check and the Reference-FMUs do.

For each FMU, ``fmus/<folder>/reference/`` holds

* ``<Model>_in.csv``  the input signals (fmpy's CSV: a quoted header, ``"time"`` first; a repeated time
  is a step, between rows a Real input is interpolated linearly; fmpy makes each step a
  communication point of its own, so the result has a row there too, and the steps sit off the
  regular grid, so that no rounding of a grid time decides which side of one it falls on);
* ``<Model>_ref.opt`` the experiment, cross-check keys: StartTime, StopTime, StepSize (the fixed
  communication step, which fmpy takes as ``--output-interval`` for co-simulation), RelTol (passed
  on; these fixed-step FMUs do not use it) and OutputInterval (= StepSize: a row per step);
* ``<Model>_ref.csv`` the expected result: fmpy's CSV of every output, as ``fmpy simulate
  --output-file`` writes it;
* ``README.txt``      the one fmpy command that reproduces the result, start values included.

orchestrator/build.py ships these files in each FMU's ``documentation/`` folder, beside index.html, so
that a user with nothing but fmpy can check an FMU:  run the command from README.txt next to the FMU
and compare the output file with ``<Model>_ref.csv``.  The runs are deterministic (fixed steps, no
clock, no randomness): the same FMU gives the same bytes.

Regenerate, after a change that moves the FMUs' results, with
``python -m fmus.reference_results [--fmus DIR]`` (builds the FMUs into a temporary folder unless
given one), and check with ``pytest tests/fmus/test_reference_results.py``.
"""
from __future__ import annotations

import argparse
import shlex
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Case:
    model: str
    folder: str             #: under fmus/
    what: str               #: one line: what the case exercises
    stop_time: float
    step_size: float        #: the communication step = the output interval
    start_values: dict      #: {name: value}, given on the command line
    inputs: tuple           #: ((time, {input name: value}), ...), written as rows of <Model>_in.csv

    @property
    def folder_path(self) -> Path:
        return ROOT / "fmus" / self.folder / "reference"

    def files(self) -> dict[str, Path]:
        d = self.folder_path
        return {k: d / n for k, n in (("in", f"{self.model}_in.csv"), ("ref", f"{self.model}_ref.csv"),
                                      ("opt", f"{self.model}_ref.opt"), ("readme", "README.txt"))}

    def command(self) -> str:
        """The fmpy command, run in a folder holding the FMU and these files."""
        starts = "".join(f" {shlex.quote(k)} {v!r}" for k, v in self.start_values.items())
        starts = f" --start-values{starts}" if starts else ""     # one option: fmpy keeps only its last
        return (f"fmpy simulate {self.model}.fmu --input-file {self.model}_in.csv --start-time 0"
                f" --stop-time {self.stop_time!r} --output-interval {self.step_size!r}"
                f" --relative-tolerance {RELTOL!r}{starts} --output-file {self.model}_out.csv")


#: RelTol of the .opt files (the cross-check requires the key; the FMUs step at fixed internal steps)
RELTOL = 1e-6


def _vec(name, values):
    return {f"{name}[{i + 1}]": float(v) for i, v in enumerate(values)}


_WORKING = {f"failed[{i}]": 0.0 for i in range(1, 5)}     # the 4 gimbals all working

# CmgArray: a piecewise gimbal rate command, constant, a step at 1.005 s, a ramp to rest from 2.005 s to 3 s
_R1, _R2 = [0.3, -0.2, 0.1, 0.25], [-0.4, 0.5, 0.2, -0.1]
# SteeringLaw, default law, near a non-singular configuration (the gimbals drifting slowly): a torque
# request turning and growing
_SIGMA, _DRIFT = np.array([0.4, -0.9, 1.3, 0.2]), np.array([0.05, 0.05, -0.05, -0.05])
_TORQUE = [(t, [0.2 * np.cos(t), 0.15 * np.sin(t), 0.1 + 0.05 * t]) for t in np.linspace(0.0, 2.0, 9)]
# Spacecraft: coasting with an initial rate while the CMG momentum ramps up and holds
_H = [0.2, -0.1, 0.15]          # reached at 2 s; torque_cmg = dh/dt = _H / 2 s, then 0 from 2.005 s
_H_DOT, _H_END, _NONE = list(np.divide(_H, 2.0)), list(np.multiply(_H, 2.005 / 2.0)), [0.0] * 3
# then a constant external torque, and a commanded target (the inputs left at zero: none, the parameter's)
_TAU_EXT, _NO_TARGET, _W_TARGET = [0.02, -0.01, 0.03], [0.0] * 4, [0.0, 0.0, 0.1]
_TARGET = [1.0, 0.0, 0.0, 0.0]
_TARGET_END = [float(np.cos(0.1 * 0.995 / 2)), 0.0, 0.0, float(np.sin(0.1 * 0.995 / 2))]

CASES = (
    Case("CmgArray", "cmg_array", "piecewise gimbal rate command: constant, a step at 1.005 s, a ramp to 0 "
         "from 2.005 s to 3 s, then rest", 4.0, 0.01, {},
         ((0.0, {**_vec("gimbal_rate_cmd", _R1), **_WORKING}),
          (1.005, {**_vec("gimbal_rate_cmd", _R1), **_WORKING}),
          (1.005, {**_vec("gimbal_rate_cmd", _R2), **_WORKING}),
          (2.005, {**_vec("gimbal_rate_cmd", _R2), **_WORKING}),
          (3.0, {**_vec("gimbal_rate_cmd", [0.0] * 4), **_WORKING}),
          (4.0, {**_vec("gimbal_rate_cmd", [0.0] * 4), **_WORKING}))),
    Case("SteeringLaw", "steering", "default law (its start value), gimbal angles drifting slowly from a "
         "non-singular configuration, a torque request turning and growing over 2 s", 2.0, 0.01, {},
         tuple((float(t), {**_vec("torque_cmd", tau), **_vec("gimbal_angle", _SIGMA + _DRIFT * t), **_WORKING})
               for t, tau in _TORQUE)),
    Case("Spacecraft", "spacecraft", "coasting from omega0 = (0.05, -0.02, 0.03) rad/s while the CMG momentum "
         "ramps to (0.2, -0.1, 0.15) N.m.s over 2 s and holds; from 3.005 s an external torque (0.02, -0.01, "
         "0.03) N.m, from 4.005 s a commanded target turning at (0, 0, 0.1) rad/s", 5.0, 0.01,
         _vec("omega0", [0.05, -0.02, 0.03]),
         tuple((t, {**_vec("h_cmg", h), **_vec("torque_cmg", tc), **_vec("torque_ext", te), **_vec("q_target_cmd", qt),
                    **_vec("omega_target", wt)})
               for t, h, tc, te, qt, wt in (
                   (0.0, [0.0] * 3, _H_DOT, _NONE, _NO_TARGET, _NONE),
                   (2.005, _H_END, _H_DOT, _NONE, _NO_TARGET, _NONE),
                   (2.005, _H_END, _NONE, _NONE, _NO_TARGET, _NONE),
                   (3.005, _H_END, _NONE, _NONE, _NO_TARGET, _NONE),
                   (3.005, _H_END, _NONE, _TAU_EXT, _NO_TARGET, _NONE),
                   (4.005, _H_END, _NONE, _TAU_EXT, _NO_TARGET, _NONE),
                   (4.005, _H_END, _NONE, _TAU_EXT, _TARGET, _W_TARGET),
                   # q_target_cmd is interpolated linearly between rows: the target turns at about omega_target
                   (5.0, _H_END, _NONE, _TAU_EXT, _TARGET_END, _W_TARGET)))),
)

CASE = {c.model: c for c in CASES}


def input_csv(case: Case) -> str:
    names = list(case.inputs[0][1])
    lines = [",".join(f'"{n}"' for n in ["time", *names])]
    lines += [",".join(repr(float(v)) for v in [t, *(row[n] for n in names)]) for t, row in case.inputs]
    return "\n".join(lines) + "\n"


def opt_text(case: Case) -> str:
    return (f"StartTime,0.0\nStopTime,{case.stop_time!r}\nStepSize,{case.step_size!r}\n"
            f"RelTol,{RELTOL!r}\nOutputInterval,{case.step_size!r}\n")


def readme_text(case: Case) -> str:
    return (f"Reference result of {case.model} (FMI cross-check layout; cmgsim fmus/reference_results.py).\n"
            f"Case: {case.what}.\n"
            f"Experiment: {case.model}_ref.opt.  Inputs: {case.model}_in.csv.  Expected outputs: {case.model}_ref.csv.\n"
            f"Start values: {', '.join(f'{k} = {v!r}' for k, v in case.start_values.items()) or 'none (the defaults)'}.\n"
            f"Check, in a folder holding {case.model}.fmu and these files:\n\n"
            f"    {case.command()}\n\n"
            f"{case.model}_out.csv then equals {case.model}_ref.csv (the runs are deterministic: the same FMU\n"
            f"gives the same bytes; cmgsim's test compares the values exactly).\n")


def simulate(case: Case, fmu: Path, input_file: Path) -> np.ndarray:
    """The result of the case's command, run in-process as fmpy's command line runs it."""
    from fmpy import simulate_fmu
    from fmpy.util import read_csv
    return simulate_fmu(str(fmu), start_time=0.0, stop_time=case.stop_time, output_interval=case.step_size,
                        relative_tolerance=RELTOL, start_values={k: repr(v) for k, v in case.start_values.items()},
                        input=read_csv(str(input_file)))


def write_reference(fmu_dir: Path, models=None) -> list[Path]:
    """Write every case's files (or those of ``models``) from the FMUs in fmu_dir; returns the paths."""
    from fmpy.util import write_csv
    written = []
    for case in CASES:
        if models is not None and case.model not in models:
            continue
        f = case.files()
        case.folder_path.mkdir(parents=True, exist_ok=True)
        f["in"].write_text(input_csv(case), encoding="utf-8")
        f["opt"].write_text(opt_text(case), encoding="utf-8")
        f["readme"].write_text(readme_text(case), encoding="utf-8")
        write_csv(str(f["ref"]), simulate(case, Path(fmu_dir) / f"{case.model}.fmu", f["in"]))
        written += list(f.values())
    return written


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--fmus", type=Path, help="folder of built FMUs (default: build them into a temporary one)")
    args = parser.parse_args(argv)
    if args.fmus is not None:
        paths = write_reference(args.fmus)
    else:
        from orchestrator.build import build_fmus
        with tempfile.TemporaryDirectory(prefix="cmgsim_ref_") as tmp:
            build_fmus(tmp)
            paths = write_reference(Path(tmp))
    for p in paths:
        print(p.relative_to(ROOT))


if __name__ == "__main__":
    main()
