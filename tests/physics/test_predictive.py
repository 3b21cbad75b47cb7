"""The predictive law (code 9, cmgphysics.steering.predictive_null_motion): its prediction, its choice, its
limits and its parameters' checks."""
import numpy as np
import pytest

from cmgphysics import measures
from cmgphysics.kinematics import GEOMETRIES, pyramid
from cmgphysics.steering import (LAW_NAMES, PREDICTION_COMMITS_MAX, PREDICTION_STEPS_MAX, SteeringParams,
                                 prediction_costs, prediction_plan, prediction_steps, steer)
from cmgphysics import steering

PRED, SR = LAW_NAMES["predictive"], LAW_NAMES["sr_inverse"]
ARRAY = pyramid()


def rollout(array, sigma, tau, params, sign, commit, steps):
    """The cost of one candidate written independently of the law's plain floats: numpy's solve for the SR
    rate on J / h, measures.null_vector, the rate limit, Euler steps of pred_step."""
    s, cost = np.array(sigma, float), 0.0
    tau, h = np.asarray(tau, float), np.mean(array.w)
    for k in range(steps):
        J = array.jacobian(s)
        A = J / h
        M = A @ A.T
        r = A.T @ np.linalg.solve(M + params.alpha0 * np.exp(-params.mu * np.linalg.det(M)) * np.eye(3), tau) / h
        if k < commit:
            N = measures.null_vector(J)
            r = r + sign * params.pred_null_rate * N / np.linalg.norm(N)
        nr = np.linalg.norm(r)
        if nr > params.rate_norm_max:
            r = r * (params.rate_norm_max / nr)
        cost += params.pred_step * np.linalg.norm(J @ r - tau) / np.linalg.norm(tau)
        s = s + params.pred_step * r
    return cost


@pytest.mark.parametrize("h", [1.0, 10.0])
def test_the_prediction_costs_each_candidate_as_documented(h):
    """Away from singularities (a short horizon, a small request) every candidate's cost equals an independent
    numpy rollout of its definition, in the documented order: tracking first, then + and - for each length;
    the request scaled with the wheels (h = 10 N.m.s) costs the same (the SR weight is on J / h)."""
    p = SteeringParams(pred_horizon=0.4, pred_commit_step=0.1, pred_commit_max=0.3)
    array = pyramid(h)
    sigma, tau = [0.4, -0.3, 0.2, 0.6], [0.05 * h, -0.1 * h, 0.08 * h]
    K, commits = prediction_plan(p)
    assert (K, commits) == (20, [5, 10, 15])
    costs = prediction_costs(array, sigma, tau, p)
    assert [(c[0], c[1]) for c in costs] == [(0.0, 0), (1.0, 5), (-1.0, 5), (1.0, 10), (-1.0, 10), (1.0, 15),
                                             (-1.0, 15)]
    for sign, commit, cost in costs:
        assert cost == pytest.approx(rollout(array, sigma, tau, p, sign, commit, K), rel=1e-9, abs=1e-15)
    assert costs[0][2] < 1e-3             # regular: SR's error is tiny
    if h != 1.0:
        assert [c[2] for c in costs] == pytest.approx([c[2] for c in prediction_costs(pyramid(1.0), sigma,
                                                       [x / h for x in tau], p)], rel=1e-12)
    assert max(c[2] for c in costs) > costs[0][2]      # the null motion runs into the rate limit's error


def test_the_predicted_steps_are_the_documented_count(monkeypatch):
    """One evaluation takes K + 2 sum(K - c) + 2 max(c) predicted steps (tracking, then each side's null motion
    with a tail of tracking for every length): the cost per call the law's parameters set."""
    calls = []
    real = steering._predicted_step
    monkeypatch.setattr(steering, "_predicted_step", lambda *a: calls.append(1) or real(*a))
    p = SteeringParams()
    K, commits = prediction_plan(p)
    steer(PRED, ARRAY, np.zeros(4), [1.0, 0.0, 0.0], params=p)
    assert len(calls) == K + 2 * sum(K - c for c in commits) + 2 * max(commits) == prediction_steps(K, commits) == 1000


def test_null_motion_adds_no_torque_and_has_the_set_speed():
    rng = np.random.default_rng(3)
    p = SteeringParams(rate_norm_max=1e9)
    moved = 0
    for _ in range(12):
        sigma, tau = rng.uniform(-np.pi, np.pi, 4), rng.normal(size=3)
        if measures.manipulability(ARRAY.jacobian(sigma)) < 0.2:
            continue
        a, b = steer(PRED, ARRAY, sigma, tau, params=p), steer(SR, ARRAY, sigma, tau, params=p)
        J = ARRAY.jacobian(sigma)
        assert np.linalg.norm(J @ (a.rate - b.rate)) <= 1e-12
        extra = np.linalg.norm(a.rate - b.rate)
        assert extra == 0.0 or extra == pytest.approx(p.pred_null_rate, rel=1e-12)
        moved += extra > 0
    assert moved >= 1          # some of these states call for null motion


def test_it_steers_round_the_thesis_singularity():
    """The thesis's request (1, 0, 0) N.m from sigma = 0: tracking alone (the SR inverse) is predicted to lose
    the torque for more than half a second at the internal singularity ahead (simulation I), and the law
    chooses null motion at once, the candidate predicted to lose almost none."""
    p = SteeringParams()
    costs = prediction_costs(ARRAY, [0.0] * 4, [1.0, 0.0, 0.0], p)
    best = min(costs, key=lambda c: c[2])
    assert costs[0][2] > 0.5 and best[2] < 0.2 and best[0] != 0.0
    res = steer(PRED, ARRAY, np.zeros(4), [1.0, 0.0, 0.0], params=p)
    assert np.linalg.norm(res.rate - steer(SR, ARRAY, np.zeros(4), [1.0, 0.0, 0.0], params=p).rate) > 1.0


def test_without_redundancy_or_request_it_is_the_sr_inverse():
    arr = GEOMETRIES["pyramid3"].array(1.0)
    sigma, tau = np.array([0.3, -0.2, 0.5]), np.array([0.2, -0.1, 0.3])
    assert steer(PRED, arr, sigma, tau).rate.tolist() == steer(SR, arr, sigma, tau).rate.tolist()
    assert steer(PRED, ARRAY, np.full(4, 0.3), np.zeros(3)).rate.tolist() == [0.0] * 4


@pytest.mark.parametrize("changes, words", [
    (dict(pred_horizon=1000.0), ["pred_horizon / pred_step", f"1 to {PREDICTION_STEPS_MAX}"]),
    (dict(pred_horizon=0.001), ["pred_horizon / pred_step", "prediction steps"]),
    (dict(pred_commit_step=2.0), ["pred_commit_step = 2.0", "pred_commit_max = 1.2", "no candidate"]),
    (dict(pred_commit_step=0.01), ["pred_commit_max / pred_commit_step", f"{PREDICTION_COMMITS_MAX}"]),
    (dict(pred_horizon=100.0, pred_step=0.01), ["predicted steps a call", f"at most {PREDICTION_STEPS_MAX}"]),
])
def test_parameters_it_cannot_run_with_are_refused_naming_them(changes, words):
    p = SteeringParams(**changes)
    with pytest.raises(ValueError) as info:
        prediction_plan(p)
    for w in words:
        assert w in str(info.value)
    with pytest.raises(ValueError):
        steer(PRED, ARRAY, np.zeros(4), [1.0, 0.0, 0.0], params=p)


def test_commit_lengths_are_rounded_clipped_and_distinct():
    assert prediction_plan(SteeringParams()) == (100, [10, 20, 30, 40, 50, 60])
    # lengths past the horizon are clipped to it, once
    assert prediction_plan(SteeringParams(pred_horizon=0.5, pred_commit_max=1.2)) == (25, [10, 20, 25])
    # shorter than a prediction step: one step
    assert prediction_plan(SteeringParams(pred_commit_step=0.004, pred_commit_max=0.004)) == (100, [1])
