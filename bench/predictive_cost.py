"""What the predictive law (9) costs a flight computer: one call of its compiled kernel, and one step of the
SteeringLaw FMU through fmpy, at its defaults and at other horizons, steps and numbers of null-motion lengths.

Four rounds; each prints the machine's calibration (bench/cosim_overhead.py's pure-Python loop) and every
setting's cost, DSEA (8) beside it; the last lines give run 1 and the median of the four.  The law's cost is
its predicted steps (cmgphysics.steering.prediction_steps, docs/theory.md), printed with each setting.
Run: .venv/bin/python bench/predictive_cost.py
"""
import statistics
import sys
import timeit
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from cmgphysics.steering import SteeringParams, prediction_plan, prediction_steps  # noqa: E402
from cosim_overhead import calibration  # noqa: E402
from fmu_profile import profile  # noqa: E402
from kernels import compiled_outputs  # noqa: E402
from orchestrator.build import ensure_fmus  # noqa: E402

ROUNDS = 4
#: (label, the law's parameter changes): the defaults, then one change at a time
SETTINGS = (("defaults: horizon 2 s, step 0.02 s, lengths 0.2-1.2 s", {}),
            ("horizon 1 s", {"pred_horizon": 1.0}),
            ("horizon 4 s", {"pred_horizon": 4.0}),
            ("step 0.04 s", {"pred_step": 0.04}),
            ("step 0.01 s", {"pred_step": 0.01}),
            ("lengths every 0.1 s to 1.2 s", {"pred_commit_step": 0.1}))
#: the state of bench/kernels.py and bench/fmu_profile.py: a regular configuration, a moderate request
SIGMA, TAU = [0.3, -0.2, 0.5, 0.1], [0.2, -0.1, 0.3]


def steps(changes: dict) -> int:
    return prediction_steps(*prediction_plan(SteeringParams(**changes)))


def one_round(fmu: Path) -> dict:
    out = {"calibration ms": calibration()}
    dsea = compiled_outputs(np.array(SIGMA), np.array(TAU), laws=(8,))[8]
    out["DSEA (8): one call, us"] = 1e6 * min(timeit.repeat(dsea, number=2000, repeat=5)) / 2000
    for label, changes in SETTINGS:
        call = compiled_outputs(np.array(SIGMA), np.array(TAU), laws=(9,), changes=changes)[9]
        out[f"{label}: one call, us"] = 1e6 * min(timeit.repeat(call, number=20, repeat=5)) / 20
    steer_in = {**{f"torque_cmd[{i}]": x for i, x in enumerate(TAU, 1)},
                **{f"gimbal_angle[{i}]": x for i, x in enumerate(SIGMA, 1)}}
    out["DSEA (8): one step through fmpy, us"] = 1e6 * profile(fmu, "pc-8", {"law": 8}, steer_in)
    out["defaults: one step through fmpy, us"] = 1e6 * profile(fmu, "pc-9", {"law": 9}, steer_in)
    return out


def main():
    fmu = ensure_fmus(ROOT / "build" / "fmus") / "SteeringLaw.fmu"
    for label, changes in SETTINGS:
        print(f"{label}: {steps(changes)} predicted steps a call")
    rounds = []
    for r in range(ROUNDS):
        rounds.append(one_round(fmu))
        print(f"round {r + 1}: " + "; ".join(f"{k} {v:.1f}" for k, v in rounds[-1].items()))
    print(f"run 1 and (median of {ROUNDS}):")
    for key in rounds[0]:
        print(f"  {key}: {rounds[0][key]:.1f} ({statistics.median(x[key] for x in rounds):.1f})")


if __name__ == "__main__":
    main()
