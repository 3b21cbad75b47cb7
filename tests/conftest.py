import pytest

from support import ARRAYS


@pytest.fixture(scope="session")
def fmu_paths(tmp_path_factory):
    """The three FMUs, built once per test session into a temporary folder."""
    from orchestrator.build import build_fmus
    return build_fmus(tmp_path_factory.mktemp("fmus"))


@pytest.fixture(scope="session")
def array_fmu_paths(fmu_paths):
    """The CmgArray_<key> and SteeringLaw_<key> FMUs of the arrays in support.ARRAYS (those the shipped
    scenarios pick, and the one the FMU tests check beside the pyramid), built once into the same folder."""
    from orchestrator.build import array_specs, build_fmus
    folder = next(iter(fmu_paths.values())).parent
    return build_fmus(folder, [s.model for key in ARRAYS for s in array_specs(key)])


@pytest.fixture(scope="session")
def all_fmu_paths(fmu_paths, array_fmu_paths):
    """{model: path} of the three FMUs and of the arrays' ones."""
    return {**fmu_paths, **array_fmu_paths}


@pytest.fixture(scope="session")
def fmu_dir(fmu_paths, array_fmu_paths):
    """The folder holding them all."""
    return next(iter(fmu_paths.values())).parent
