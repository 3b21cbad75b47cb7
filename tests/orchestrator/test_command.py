"""Set-up and waiting (issue 27): what `make run` and `make test` install, and what a short run imports and
computes when the user asks for less."""
import json
import subprocess
import sys
import tomllib

from support import ROOT, SCEN


def make_dry_run(target: str) -> list[str]:
    """The commands `make TARGET` would run from scratch (make -n -B: nothing run, every target out of date)."""
    r = subprocess.run(["make", "-n", "-B", target], cwd=ROOT, capture_output=True, text=True, check=True)
    return r.stdout.splitlines()


def pip_installs(lines: list[str]) -> list[str]:
    return [line for line in lines if " -m pip install " in line]


def test_make_run_installs_what_running_needs_quietly_and_make_test_the_test_extras_too():
    run, test = pip_installs(make_dry_run("run")), pip_installs(make_dry_run("test"))
    assert run and test
    assert all("--quiet --quiet" in line for line in run + test)          # errors only
    assert not any("[test]" in line for line in run) and any("'.[test]'" in line for line in test)
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]["test"]
    assert "pytest>=8" in extras                                           # the tests' own needs are extras
    assert any("the FMUs are in build/fmus/" in line for line in make_dry_run("run"))


def test_the_package_license_is_an_spdx_string_with_a_setuptools_that_takes_it():
    """A license table makes setuptools print its deprecation banner at every install."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert project["project"]["license"] == "MIT"
    assert "setuptools>=77" in project["build-system"]["requires"]


def imported_by_run(tmp_path, *options) -> dict:
    """(which heavy modules a short `cmgsim run` imported, its summary), in a process of its own."""
    code = ("import sys; from orchestrator.cli import main; "
            f"status = main({['run', str(SCEN / 'sim1_constant_torque.toml'), '--stop', '0.2', '--out', str(tmp_path), *options]!r}); "
            "print({m: m in sys.modules for m in ('matplotlib', 'scipy.optimize')}, status)")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    modules, status = r.stdout.splitlines()[-1].rsplit(" ", 1)
    assert status == "0"
    return eval(modules)


def test_a_run_without_reference_and_figure_neither_computes_them_nor_imports_matplotlib(tmp_path, fmu_dir):
    assert imported_by_run(tmp_path / "a", "--fmus", str(fmu_dir), "--no-reference", "--no-figure") == \
        {"matplotlib": False, "scipy.optimize": False}        # the score's envelope search: the FMU's compiled one
    s = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert "reference" not in s and "figures" not in s
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["result.csv", "summary.json"]
    assert imported_by_run(tmp_path / "b", "--fmus", str(fmu_dir))["matplotlib"]
    assert json.loads((tmp_path / "b" / "summary.json").read_text())["reference"]["available"]


def test_a_run_that_builds_the_fmus_says_where_before_it_builds_them(tmp_path, fmu_paths, monkeypatch, capsys):
    import shutil

    from orchestrator import build, cli
    folder = tmp_path / "fmus"
    folder.mkdir()
    for model in ("SteeringLaw", "Spacecraft"):                  # CmgArray missing
        shutil.copy2(fmu_paths[model], folder / f"{model}.fmu")
    built = []

    def build_fmus(out_dir, models=None):              # copy it in, as a build would leave it
        built.append(list(models))
        shutil.copy2(fmu_paths["CmgArray"], folder / "CmgArray.fmu")
        (folder / "CmgArray.fmu").touch()
    monkeypatch.setattr(build, "build_fmus", build_fmus)
    args = ["run", str(SCEN / "sim1_constant_torque.toml"), "--stop", "0.1", "--fmus", str(folder), "--no-figure",
            "--out", str(tmp_path / "out")]
    assert cli.main(args) == 0 and built
    assert capsys.readouterr().err == (f"cmgsim: building the FMUs into {folder}/ (missing or older than their "
                                       f"sources; a minute or so)\n")
    assert cli.main(args) == 0 and len(built) == 1                 # nothing to build: nothing said
    assert capsys.readouterr().err == ""
