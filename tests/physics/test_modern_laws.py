"""Steering laws from the literature after the thesis: SDA (Ford and Hall 2000), o-DSR (Wie 2005) and
DSEA (Valk, Berry and Vallery 2018), each against its published definition and, where the paper
gives them, its published numbers."""
import numpy as np
import pytest
from hypothesis import assume, given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from cmgphysics import measures
from cmgphysics.dsea import damping
from cmgphysics.kinematics import pyramid
from cmgphysics.simulate import constant_torque, simulate_open_loop
from cmgphysics.singularity import envelope_extent
from cmgphysics.steering import LAW_NAMES, SteeringParams, gsr_dither, steer

PROPS = settings(max_examples=60, deadline=None)
ARR = pyramid(1.0)
SDA, ODSR, DSEA = LAW_NAMES["sda"], LAW_NAMES["odsr"], LAW_NAMES["dsea"]
FREE = SteeringParams(rate_norm_max=1e9)
sigmas = arrays(float, 4, elements=st.floats(-np.pi, np.pi))
torques = arrays(float, 3, elements=st.floats(-2.0, 2.0)).filter(lambda v: np.linalg.norm(v) > 1e-2)


def smallest(F):
    U, S, Vt = np.linalg.svd(F)
    return U[:, -1], S[-1]


def distinct_smallest(F) -> bool:
    """The smallest singular value is simple (where two coincide, as at sigma_i all equal on the
    pyramid, 'the' singular direction is any vector of a plane and the filter picks one)."""
    S = np.linalg.svd(F, compute_uv=False)
    return S[-2] - S[-1] > 1e-3 * S[0]


def sda_definition(F, tau, h, p):
    """Valk et al. eq. 39: F° = F^T (F F^T + alpha u_m u_m^T)^-1, alpha from eq. 40."""
    u, s = smallest(F)
    alpha = p.sda_sv_min ** 2 * np.exp(p.sda_eta * (p.sda_sv_min ** 2 - s ** 2))
    return F.T @ np.linalg.inv(F @ F.T + alpha * np.outer(u, u)), alpha


@PROPS
@given(sigma=sigmas, tau=torques, h=st.floats(0.1, 100.0))
def test_sda_is_the_filtered_inverse_and_errs_along_the_singular_direction_only(sigma, tau, h):
    arr = pyramid(h)
    J = arr.jacobian(sigma)
    assume(distinct_smallest(J))
    Fo, alpha = sda_definition(J / h, tau, h, FREE)
    rate = steer(SDA, arr, sigma, tau, 0.0, FREE).rate_unlimited
    np.testing.assert_allclose(rate, Fo @ tau / h, rtol=1e-9, atol=1e-9 * np.linalg.norm(rate))
    u, s = smallest(J / h)
    err = tau - J @ rate
    # e = alpha / (s_m^2 + alpha) (u_m . tau) u_m (Valk et al. eq. 41 without secondary rates)
    np.testing.assert_allclose(err, alpha / (s ** 2 + alpha) * (u @ tau) * u, atol=1e-9 * np.linalg.norm(tau))


def test_sda_damping_is_the_papers():
    # eq. 40: half the output along u_m where s_m = sigma_min, 0.117 sigma_min^2 ... at s_m = 0
    assert damping(0.25, 0.25, 10.0) == pytest.approx(0.0625)
    assert damping(0.0, 0.25, 10.0) == pytest.approx(0.0625 * np.exp(0.625))
    assert damping(0.849, 0.25, 10.0) == pytest.approx(8.7e-5, rel=0.01)     # zero momentum, beta 53.13 deg


@PROPS
@given(sigma=sigmas, tau=torques, t=st.floats(0, 10), w=arrays(float, 4, elements=st.floats(1e-3, 1.0)),
       h=st.floats(0.1, 100.0))
def test_odsr_is_wies_weighted_inverse(sigma, tau, t, w, h):
    arr = pyramid(h)
    p = FREE.replace(odsr_weights=tuple(w))
    A = arr.jacobian(sigma) / h
    lam = p.alpha0 * np.exp(-p.mu * np.linalg.det(A @ A.T))
    W = np.full((4, 4), lam)
    np.fill_diagonal(W, w)
    E = np.array(gsr_dither(t, p))
    expected = W @ A.T @ np.linalg.solve(A @ W @ A.T + lam * E, tau) / h
    rate = steer(ODSR, arr, sigma, tau, t, p).rate_unlimited
    np.testing.assert_allclose(rate, expected, rtol=1e-8, atol=1e-9 * np.linalg.norm(expected))


def test_odsr_refuses_a_weight_vector_of_the_wrong_size():
    with pytest.raises(ValueError, match="odsr_weights has 3 values for 4 gimbals"):
        steer(ODSR, ARR, np.zeros(4), [1.0, 0.0, 0.0], 0.0, FREE.replace(odsr_weights=(1.0, 1.0, 1.0)))


# --------------------------------------------------------------------------- DSEA

VALK = pyramid(10.0, 53.13)               # Valk et al. Table 2: 10 N.m.s per CMG, beta = acos(0.6)
VALK_PARAMS = SteeringParams(rate_norm_max=1e9, dsea_tau_max=10.0, dsea_tau_min=1e-3,     # their Table 3
                             sda_sv_min=0.25)


def test_dsea_starts_the_x_maneuver_as_the_paper_does():
    # Fig. 5: M = (10, 0, 0) N.m from zero momentum; only gimbal 2 is anti-saturated, and its secondary
    # rate starts at about -0.42 rad/s (Fig. 5d)
    res = steer(DSEA, VALK, np.zeros(4), [10.0, 0.0, 0.0], 0.0, VALK_PARAMS)
    theta, gs = np.array(res.memory["theta"]), np.array(res.memory["gs"])
    np.testing.assert_array_equal(theta, [0, -1, 0, 0])
    assert gs[1] == pytest.approx(-0.4176, abs=1e-4) and np.all(gs[[0, 2, 3]] == 0)


def test_dsea_refuses_a_request_its_escape_term_cannot_represent():
    # eq. 46 holds |tau|^3: a float power beyond 1.8e308 raises OverflowError, which must become a
    # refusal naming the request (as the FMU reports a model error), not an internal error
    steer(DSEA, VALK, np.zeros(4), [5e102, 0.0, 0.0], 0.0, VALK_PARAMS)      # |tau|^3 still finite
    with pytest.raises(FloatingPointError, match=r"torque request of 6e\+102 N.m"):
        steer(DSEA, VALK, np.zeros(4), [6e102, 0.0, 0.0], 0.0, VALK_PARAMS)


def test_dsea_chooses_the_papers_signs_at_the_external_singularity():
    # Fig. 6: M = (-10, 0, 0) N.m from (-90, 180, 90, 0) deg, all four gimbals anti-saturated; the
    # paper's choice theta2 = theta4 = 1, theta1 = theta3 = -1, with magnitudes from eq. 46
    sigma = np.deg2rad([-90.0, 180.0, 90.0, 0.0])
    res = steer(DSEA, VALK, sigma, [-10.0, 0.0, 0.0], 0.0, VALK_PARAMS)
    np.testing.assert_array_equal(res.memory["theta"], [-1, 1, -1, 1])
    np.testing.assert_allclose(np.abs(res.memory["gs"]), [1.08, 3.0, 1.08, 3.0], atol=0.01)


def test_dsea_is_scale_free_in_momentum_and_torque():
    # the paper's array and request, and ours (h = 1 N.m.s, unit torque) with the paper's set scaled
    # (the torques' defaults; sigma_min = 0.25, not the default 0.05)
    sigma = np.deg2rad([-80.0, 15.0, 70.0, -10.0])
    big = steer(DSEA, VALK, sigma, [10.0, 1.0, -2.0], 0.0, VALK_PARAMS)
    small = steer(DSEA, pyramid(1.0, 53.13), sigma, [1.0, 0.1, -0.2], 0.0, FREE.replace(sda_sv_min=0.25))
    np.testing.assert_allclose(big.rate, small.rate, rtol=1e-12, atol=1e-12)


@PROPS
@given(sigma=sigmas, tau=torques)
def test_dsea_without_escape_rate_is_sda_and_its_error_lies_along_the_singular_direction(sigma, tau):
    assume(distinct_smallest(ARR.jacobian(sigma)))
    off = steer(DSEA, ARR, sigma, tau, 0.0, FREE.replace(dsea_d0=0.0)).rate_unlimited
    np.testing.assert_allclose(off, steer(SDA, ARR, sigma, tau, 0.0, FREE).rate_unlimited, rtol=1e-12, atol=1e-12)
    res = steer(DSEA, ARR, sigma, tau, 0.0, FREE)
    u, _ = smallest(ARR.jacobian(sigma))
    err = tau - ARR.jacobian(sigma) @ res.rate_unlimited
    # eq. 41: the secondary rates pass through (I - F° F) and so add error only along u_m
    np.testing.assert_allclose(err - (u @ err) * u, 0.0, atol=1e-9 * (1 + np.linalg.norm(res.rate_unlimited)))


def test_dsea_keeps_its_signs_within_the_hysteresis_band_and_forgets_them_when_idle():
    sigma = np.deg2rad([-90.0, 180.0, 90.0, 0.0])
    tau = [-1.0, 0.0, 0.0]
    fresh = steer(DSEA, ARR, sigma, tau, 0.0, FREE)
    # a memory with the opposite signs on the same gimbals: the costs are equal (theta and -theta),
    # so Algorithm 2 keeps the remembered signs
    flipped = {"theta": [-x for x in fresh.memory["theta"]], "gs": [-x for x in fresh.memory["gs"]]}
    kept = steer(DSEA, ARR, sigma, tau, 0.0, FREE, memory=flipped)
    assert kept.memory["theta"] == flipped["theta"]
    assert not np.allclose(kept.rate, fresh.rate)
    # no request: no secondary rate, memory cleared
    idle = steer(DSEA, ARR, sigma, [0.0, 0.0, 0.0], 0.0, FREE, memory=flipped)
    assert idle.memory == {"theta": [], "gs": []} and np.all(idle.rate == 0)


def test_dsea_passes_the_elliptic_singularity_that_traps_the_pseudoinverse():
    # thesis simulation I (unit request along x from sigma = 0): the pseudoinverse stops at the internal
    # elliptic singularity |h| = 2 cos(beta) = 1.155; DSEA escapes and goes on to the envelope (3.155)
    envelope = envelope_extent(ARR, [1.0, 0.0, 0.0])
    ends = {}
    for law in ("pseudoinverse", "dsea"):
        traj = simulate_open_loop(ARR, law, constant_torque([1.0, 0.0, 0.0]), 4.0, 0.005, record_every=10)
        ends[law] = traj.h[:, 0].max()
    assert ends["pseudoinverse"] == pytest.approx(2 * np.cos(np.deg2rad(54.74)), abs=2e-3)
    assert ends["dsea"] > 0.99 * envelope


@pytest.mark.parametrize("law", ["sda", "odsr", "dsea"])
def test_robust_laws_stay_finite_at_exact_singularities(law):
    for deg, tau in (([-90, 0, 90, 0], [1.0, 0, 0]), ([90, -90, 90, -90], [0, 0, 1.0]), ([90, 90, 90, 90], [0, 0, 1.0])):
        res = steer(law, ARR, np.deg2rad(deg), tau, 0.3, SteeringParams())
        assert np.all(np.isfinite(res.rate)) and np.linalg.norm(res.rate) <= 4.0 + 1e-12
