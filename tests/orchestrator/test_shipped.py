"""Every scenario and sweep file the project ships is one a user can run: each is checked against the
FMUs' model descriptions as `cmgsim run` and `cmgsim sweep` check it before anything is simulated."""
from __future__ import annotations

from pathlib import Path

import pytest

from support import ROOT
SCENARIOS = sorted((ROOT / "scenarios").glob("*.toml"))
SWEEPS = sorted((ROOT / "sweeps").glob("*.toml"))


def test_there_is_something_to_check():
    assert len(SCENARIOS) >= 10 and len(SWEEPS) >= 10


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_shipped_scenario_is_accepted(path, fmu_dir):
    from orchestrator.wiring import Wiring
    from orchestrator.scenario import load_scenario
    sim = Wiring(load_scenario(path), fmu_dir)
    assert sim.instances and all(i in sim.models for i in sim.instances)


@pytest.mark.parametrize("path", SWEEPS, ids=[p.stem for p in SWEEPS])
def test_shipped_sweep_is_accepted(path, fmu_dir):
    from orchestrator.sweep_file import read_sweep
    sw = read_sweep(path, fmu_dir, rebuild=False)
    assert sw.total >= 1 and sw.scenario.is_file()


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_shipped_scenario_gives_the_array_once_in_its_array_table(path):
    """Never h_wheel or skew_angle to one instance: a --set of one side only would then pass unnoticed."""
    from orchestrator.scenario import ARRAY_PARAMETERS, ELEMENT, load_scenario
    scen = load_scenario(path)
    given = [key for key in scen.parameters if ELEMENT.match(key).group(2) in ARRAY_PARAMETERS]
    assert not given, f"{path.name} gives {', '.join(given)} in [parameters]; give it in [array]"


PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_every_link_of_the_documentation_reaches_a_file(page):
    import re
    missing = [m.group(1) for m in re.finditer(r"\]\(([^)#:]+)(#[^)]*)?\)", page.read_text())
               if not (page.parent / m.group(1)).exists()]
    assert not missing, f"{page.name} links to {missing}"


def test_the_readme_quick_start_is_make_run_and_make_test():
    import re
    text = (ROOT / "README.md").read_text()
    section = text.split("## Quick start\n", 1)[1].split("\n## ", 1)[0]
    commands = [line.split("#")[0].strip() for line in section.splitlines() if line.startswith("    ")]
    assert commands == ["make run", "make test"]
    assert len(text.splitlines()) <= 160 and not re.search(r"tests/\S+\.py", text)    # short, for users
