"""Hardware faults, rate limits, checkpoints and bad input (issue: reliability)."""
import numpy as np
import pytest

from orchestrator.run import column, run_scenario
from test_orchestrator import SCEN


@pytest.fixture(scope="module")
def fmu_dir(fmu_paths):
    return next(iter(fmu_paths.values())).parent


def failure_at(gimbal, t):
    sig = {"time": [0.0, t], "values": [[False] * 4, [i == gimbal - 1 for i in range(4)]]}
    return {"cmg.failed": sig, "steering.failed": sig}


@pytest.mark.slow
def test_a_failed_gimbal_holds_its_angle_and_the_others_finish_the_slew(fmu_dir, tmp_path):
    res = run_scenario(SCEN / "cmg_failure.toml", [], tmp_path, fmu_dir=fmu_dir, figures=False)
    s = res.summary
    assert s["failures"] == [{"gimbal": 2, "time": 5.0}]
    assert s["completed"] and s["final_att_error"] < 1e-3 and s["first_singular_time"] is None
    assert s["reference"] == {"available": False, "why": "gimbal failures are not part of the monolithic reference"}
    t = res.data[:, 0]
    sigma2 = column(res.columns, res.data, "cmg.gimbal_angle[2]")
    rate2 = column(res.columns, res.data, "cmg.gimbal_rate[2]")
    cmd2 = column(res.columns, res.data, "steering.gimbal_rate_cmd[2]")
    after = t >= 5.0
    assert np.all(sigma2[after] == sigma2[np.argmax(after)]) and np.all(rate2[after] == 0.0)
    assert np.all(cmd2[after] == 0.0)                       # the steering law stopped using it
    assert np.ptp(sigma2[~after]) > 0.1                     # it did move before


@pytest.mark.slow
def test_a_failure_the_remaining_gimbals_cannot_absorb_is_reported(fmu_dir, tmp_path):
    res = run_scenario(SCEN / "cmg_failure.toml", [], tmp_path, fmu_dir=fmu_dir, figures=False,
                       compare_reference=False, inputs=failure_at(1, 5.0))
    s = res.summary
    assert s["failures"] == [{"gimbal": 1, "time": 5.0}]
    assert not s["completed"] and s["final_att_error"] > 0.1          # measured 0.150 rad
    assert 10.0 < s["first_singular_time"] < 12.0                      # measured 10.93 s
    assert "met a singular configuration" in s["why_not_completed"]


def test_per_gimbal_rate_saturation_shows_in_the_delivered_torque(fmu_dir, tmp_path):
    res = run_scenario(SCEN / "sim1_constant_torque.toml", [("cmg.gimbal_rate_max", 0.5)], tmp_path,
                       fmu_dir=fmu_dir, figures=False, compare_reference=False, stop_time=1.0)
    delivered = column(res.columns, res.data, "cmg.torque")
    requested = column(res.columns, res.data, "steering.torque_cmd")
    promised = column(res.columns, res.data, "steering.torque_out")
    rates = column(res.columns, res.data, "cmg.gimbal_rate")
    commanded = column(res.columns, res.data, "steering.gimbal_rate_cmd")
    assert np.max(np.abs(rates)) <= 0.5
    assert np.max(np.abs(commanded)) > 1.0                  # the law asks for more than the hardware gives
    assert np.allclose(promised, requested, atol=1e-9)      # the law believes it delivers the request
    assert np.max(np.linalg.norm(delivered - requested, axis=1)) > 0.3
    unlimited = run_scenario(SCEN / "sim1_constant_torque.toml", [], tmp_path / "ref", fmu_dir=fmu_dir,
                             figures=False, compare_reference=False, stop_time=1.0)
    d = column(unlimited.columns, unlimited.data, "cmg.torque")[1:]
    assert np.allclose(d, requested[1:], atol=1e-9)         # without the limit it is delivered
