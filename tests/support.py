"""Helpers shared by the test modules (issue 12: no test module imports from another).

pytest puts this folder on sys.path (``pythonpath`` in pyproject.toml; tests/ is not a package), so a
test module takes these with ``from support import ...``.  Fixtures live in conftest.py; this module
holds plain constants, functions and classes.
"""
import subprocess
import sys
from pathlib import Path

import numpy as np
from fmpy import read_model_description

#: the repository and its scenarios
ROOT = Path(__file__).resolve().parent.parent
SCEN = ROOT / "scenarios"

#: the model names of the three FMUs (the keys of the fmu_paths fixture)
MODELS = ("CmgArray", "SteeringLaw", "Spacecraft")
#: the arrays besides the default pyramid whose FMUs the tests build (array_fmu_paths): those the shipped
#: scenarios pick; the first is the one the FMU tests check as they check the pyramid's
ARRAYS = ("roof6", "pyramid6")
#: the FMUs of ARRAYS[0] (fmus.base.model_name), and those with the three (the keys of all_fmu_paths)
ARRAY_MODELS = (f"CmgArray_{ARRAYS[0]}", f"SteeringLaw_{ARRAYS[0]}")
ALL_MODELS = MODELS + ARRAY_MODELS


def cmgsim(*args, cwd=ROOT):
    """The command line, run as `python -m orchestrator.cli ARGS` in a subprocess."""
    return subprocess.run([sys.executable, "-m", "orchestrator.cli", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=600)


class Slave:
    """An instantiated FMU2Slave with its log, through the project's process-wide callbacks.

    (fmpy.simulate_fmu with a logger of its own is not safe with pythonfmu 0.7 FMUs: see orchestrator/fmi.py.)
    """

    count = 0

    def __init__(self, path, start_values=None):
        from orchestrator.fmi import instantiate
        self.md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        Slave.count += 1
        self.fmu, self.log = instantiate(path, f"test{Slave.count}", self.md)
        self.fmu.setupExperiment(startTime=0.0)
        self.set(start_values or {})

    def set(self, values):
        for name, value in values.items():
            if self.md.modelVariables[self.vr[name]].type == "Integer":
                self.fmu.setInteger([self.vr[name]], [int(value)])
            else:
                self.fmu.setReal([self.vr[name]], [float(value)])

    def get(self, names):
        return np.array(self.fmu.getReal([self.vr[n] for n in names]))

    def outputs(self):
        return self.get([v.name for v in self.md.modelVariables if v.causality == "output"])

    def close(self, terminate: bool = True):
        """fmi2Terminate (allowed once initialized: fmus/lifecycle.py) unless told not to, then fmi2FreeInstance."""
        if terminate:
            self.fmu.terminate()
        self.fmu.freeInstance()


def fd_grad(f, x, step=1e-5):
    """The gradient of the scalar f at x by central differences (an independent check of an analytic one)."""
    g = np.zeros_like(x)
    for i in range(x.size):
        d = np.zeros_like(x)
        d[i] = step
        g[i] = (f(x + d) - f(x - d)) / (2 * step)
    return g


def sweep_runs(sw, fmu_dir) -> tuple[list[dict], dict]:
    """(the run specs of a loaded sweep with the FMUs of fmu_dir, {digest: path} of the files they name),
    the arguments of orchestrator.outcome.run_one as the local pool gives them."""
    from orchestrator.content import sweep_content
    from orchestrator.run_list import run_specs
    content = sweep_content(sw.scenario, fmu_dir)
    return run_specs(sw, content), content.paths
