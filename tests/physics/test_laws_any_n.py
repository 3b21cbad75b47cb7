"""Every steering law on arrays other than the 4-CMG pyramid: the 3-CMG pyramid (no null space: the laws
become J^-1), the 6-CMG pyramid and the 3-pair roof (three null directions), and the others of the
registry; each against its definition, computed here independently (numpy pinv, finite differences)."""
import numpy as np
import pytest

from cmgphysics import measures
from cmgphysics.kinematics import GEOMETRIES, pyramid, reference_momentum
from cmgphysics.singularity import singular_angles
from cmgphysics.steering import (LAW_NAMES, LAWS, SteeringParams, gsr_dither, law_refusal, null_space_gradient,
                                 steer)

from support import fd_grad

KEYS = ["pyramid3", "pyramid5", "pyramid6", "roof4", "roof6", "box"]
ARRAYS = {key: GEOMETRIES[key].array(1.0) for key in KEYS}
REDUNDANT = [k for k in KEYS if ARRAYS[k].n > 4]
FREE = SteeringParams(rate_norm_max=1e9)
EXACT = sorted(code for code, law in LAWS.items() if law.exact)
SNM, EJ, LG = LAW_NAMES["scaled_null_motion"], LAW_NAMES["extended_jacobian"], LAW_NAMES["local_gradient"]
SR, GSR, SDA, ODSR, DSEA = (LAW_NAMES[k] for k in ("sr_inverse", "gsr_inverse", "sda", "odsr", "dsea"))
PRED = LAW_NAMES["predictive"]


def rng(*seed):
    return np.random.default_rng([20240614, *seed])


def allowed(code, arr):
    return law_refusal(code, arr) is None


def unit(v):
    return np.asarray(v, dtype=float) / np.linalg.norm(v)


def s_min(arr, sigma):
    """Smallest singular value of J / h_ref (1 for a unit torque axis)."""
    return np.linalg.svd(arr.jacobian(sigma) / reference_momentum(arr), compute_uv=False)[-1]


def regular_states(arr, count, seed, floor=0.2):
    """Random (sigma, tau) with s_min(J/h) > floor: away from every singularity."""
    r = rng(arr.n, seed)
    out = []
    while len(out) < count:
        sigma = r.uniform(-np.pi, np.pi, arr.n)
        if s_min(arr, sigma) > floor:
            out.append((sigma, unit(r.normal(size=3)) * r.uniform(0.01, 0.5)))
    return out


def near_singular_states(arr, count, seed):
    """A singular configuration (eq. 3.6) for a random u and sign pattern, perturbed by 1e-6 .. 1e-2 rad,
    with a request partly along u."""
    r = rng(arr.n, seed, 1)
    out = []
    while len(out) < count:
        u = unit(r.normal(size=3))
        if np.min(np.linalg.norm(np.cross(arr.axes.T, u), axis=1)) < 0.05:
            continue
        sigma = singular_angles(arr, u, r.choice([1.0, -1.0], arr.n)) + 10.0 ** r.uniform(-6, -2) * r.normal(size=arr.n)
        out.append((sigma, 0.3 * unit(u + r.normal(size=3))))
    return out


def manipulability_of(arr):
    return lambda s: np.sqrt(np.linalg.det(arr.jacobian(s) @ arr.jacobian(s).T))


def y_independent(arr, sigma):
    """(I - J+ J) grad m with numpy's pinv and grad m by central differences."""
    J = arr.jacobian(sigma)
    return (np.eye(arr.n) - np.linalg.pinv(J) @ J) @ fd_grad(manipulability_of(arr), sigma)


# --------------------------------------------------------------------------- which law steers which array

@pytest.mark.parametrize("key", KEYS + ["pyramid4"])
@pytest.mark.parametrize("code", sorted(LAWS))
def test_each_law_steers_the_array_or_says_why_not(key, code):
    arr = GEOMETRIES[key].array(1.0)
    law = LAWS[code]
    sigma, tau = np.full(arr.n, 0.3), np.array([0.1, -0.2, 0.05])
    if law.max_redundancy == 1 and arr.n > 4:
        reason = law_refusal(code, arr)
        for text in (f"steering law {code} {law.name}", f"cannot steer the {arr.name}", "one degree of redundancy",
                     f"n = {arr.n} gimbals, {arr.n - 3} null directions", law.limit):
            assert text in reason
        with pytest.raises(ValueError) as info:
            steer(code, arr, sigma, tau)
        assert str(info.value) == reason
        # with gimbals failed down to four it steers again
        assert np.all(np.isfinite(steer(code, arr.subset(np.arange(4)), sigma[:4], tau).rate))
    else:
        assert law_refusal(code, arr) is None and law_refusal(law.name, arr) is None
        res = steer(code, arr, sigma, tau)
        assert res.rate.shape == (arr.n,) and np.all(np.isfinite(res.rate))
        if not law.stateful:
            assert res.memory is None


def test_the_registry_says_which_laws_stop_where():
    assert [c for c, law in LAWS.items() if law.max_redundancy is not None] == [SNM, PRED]
    assert all(LAWS[c].max_redundancy == 1 and LAWS[c].limit for c in (SNM, PRED))
    assert "eq. 5.5" in LAWS[SNM].limit and "null vector" in LAWS[PRED].limit


# --------------------------------------------------------------------------- exact laws

@pytest.mark.parametrize("key", KEYS)
@pytest.mark.parametrize("code", EXACT)
def test_exact_laws_deliver_the_request_away_from_singularity(key, code):
    arr = ARRAYS[key]
    if not allowed(code, arr):
        pytest.skip("refused (test_each_law_steers_the_array_or_says_why_not)")
    checked = 0
    for sigma, tau in regular_states(arr, 40, code):
        res = steer(code, arr, sigma, tau, 0.0, FREE)
        if code == EJ and res.je_singular:
            continue            # Baillieul's own singularities (J_e singular, J not): no exactness claimed
        J = arr.jacobian(sigma)
        assert np.linalg.norm(J @ res.rate_unlimited - tau) <= 1e-10 * max(1.0, np.linalg.norm(res.rate_unlimited))
        checked += 1
    assert checked >= 30


@pytest.mark.parametrize("code", sorted(LAWS))
def test_without_a_null_space_the_exact_laws_are_the_inverse(code):
    """The 3-CMG pyramid (n = m = 3), as three working gimbals of four: J^-1 for the exact laws, and
    det(J_e) is det(J)."""
    arr = ARRAYS["pyramid3"]
    for sigma, tau in regular_states(arr, 20, 7):
        J = arr.jacobian(sigma)
        res = steer(code, arr, sigma, tau, 0.0, FREE)
        assert res.det_je == pytest.approx(np.linalg.det(J), rel=1e-12)
        if LAWS[code].exact:
            np.testing.assert_allclose(res.rate_unlimited, np.linalg.solve(J, tau), rtol=1e-10, atol=1e-12)
    # the same as the three working gimbals of a pyramid4 with one failed
    four = pyramid(1.0).subset([True, True, False, True])
    sigma, tau = np.array([0.3, -0.4, 1.1]), np.array([0.2, 0.1, -0.3])
    if LAWS[code].exact:
        np.testing.assert_allclose(steer(code, four, sigma, tau).rate,
                                   np.linalg.solve(four.jacobian(sigma), tau), rtol=1e-10)


@pytest.mark.parametrize("key", KEYS)
def test_pseudoinverse_is_numpys_on_every_array(key):
    """The plain-float path (cmgphysics.linalg: 3 x 3 closed forms, sums over any number of columns)."""
    arr = ARRAYS[key]
    for sigma, tau in regular_states(arr, 20, 3, floor=0.05):
        np.testing.assert_allclose(steer(0, arr, sigma, tau, 0.0, FREE).rate_unlimited,
                                   np.linalg.pinv(arr.jacobian(sigma)) @ tau, rtol=1e-11, atol=1e-13)


# --------------------------------------------------------------------------- null motion

@pytest.mark.parametrize("key", KEYS)
def test_local_gradient_null_motion_is_the_projected_gradient(key):
    arr = ARRAYS[key]
    k = 0.7
    for sigma, tau in regular_states(arr, 15, 11):
        J = arr.jacobian(sigma)
        rate = steer(LG, arr, sigma, tau, 0.0, FREE.replace(gradient_gain=k)).rate_unlimited
        null = rate - np.linalg.pinv(J) @ tau
        np.testing.assert_allclose(J @ null, 0.0, atol=1e-12)                       # in the null space
        np.testing.assert_allclose(null, k * y_independent(arr, sigma), atol=1e-8)  # k (I - J+ J) grad m
        if arr.n == 3:
            np.testing.assert_allclose(null, 0.0, atol=1e-12)


@pytest.mark.parametrize("key", REDUNDANT)
def test_extended_jacobian_keeps_its_null_space_conditions(key):
    """n - m > 1 (docs/theory.md section 4): J sigma_dot = tau and N^T dy/dt = -k N^T y, so the condition
    y = (I - J+ J) grad m = 0 is approached as d|y|/dt = -k |y| (y is in the null space; any basis N)."""
    arr = ARRAYS[key]
    k = 1.3
    params = FREE.replace(ej_gain=k)
    checked = 0
    for sigma, tau in regular_states(arr, 25, 13, floor=0.3):
        res = steer(EJ, arr, sigma, tau, 0.0, params)
        sd = res.rate_unlimited
        if res.je_singular or np.linalg.norm(sd) > 20.0:
            continue
        y = y_independent(arr, sigma)
        np.testing.assert_allclose(y, null_space_gradient(arr, sigma), atol=1e-8)
        step = 1e-4 / max(1.0, np.linalg.norm(sd))
        y_dot = (y_independent(arr, sigma + step * sd) - y_independent(arr, sigma - step * sd)) / (2 * step)
        N = measures.null_space(arr.jacobian(sigma))
        assert N.shape == (arr.n, arr.n - 3)
        np.testing.assert_allclose(N.T @ y_dot, -k * (N.T @ y), atol=2e-5 * max(1.0, np.linalg.norm(sd)))
        assert y @ y_dot == pytest.approx(-k * (y @ y), abs=2e-5 * max(1.0, np.linalg.norm(sd)))
        checked += 1
    assert checked >= 15


def gcp_basis(J):
    """A smooth null-space basis, independent of the law's: column k is the generalized cross product of
    J's columns (1, 2, 3, 4 + k), placed in R^n (J N = 0 by construction)."""
    m, n = J.shape
    cols = []
    for k in range(n - m):
        idx = list(range(m)) + [m + k]
        sub = J[:, idx]
        v = np.zeros(n)
        v[idx] = [(-1) ** i * np.linalg.det(np.delete(sub, i, axis=1)) for i in range(m + 1)]
        cols.append(v)
    return np.column_stack(cols)


@pytest.mark.parametrize("key", ["pyramid6", "roof6"])
def test_extended_jacobian_is_eq_4_13_with_any_smooth_basis_on_its_manifold(key):
    """Once on y = 0 (reached here by the law itself, with no request and a fast correction), the rate is
    eq. 4.13's: [J; d(N'^T grad m)/dsigma] sigma_dot = [tau; 0] with an independent smooth basis N'."""
    arr = ARRAYS[key]
    s = regular_states(arr, 1, 17, floor=0.4)[0][0]
    for _k in range(300):       # null motion only (tau = 0), |y| ~ exp(-10 t): 3 s of Euler steps
        s = s + 1e-2 * steer(EJ, arr, s, np.zeros(3), 0.0, FREE.replace(ej_gain=10.0)).rate
    assert np.linalg.norm(y_independent(arr, s)) < 1e-7
    m = manipulability_of(arr)

    def G_prime(x):
        return gcp_basis(arr.jacobian(x)).T @ fd_grad(m, x, 1e-5)

    dG = np.array([(G_prime(s + d) - G_prime(s - d)) / 2e-4 for d in 1e-4 * np.eye(arr.n)]).T   # (n - 3, n)
    for tau in rng(5).normal(size=(3, 3)) * 0.3:
        expected = np.linalg.solve(np.vstack([arr.jacobian(s), dG]), np.append(tau, np.zeros(arr.n - 3)))
        got = steer(EJ, arr, s, tau, 0.0, FREE).rate_unlimited
        np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-6 * np.linalg.norm(expected))


def test_extended_jacobian_of_any_n_agrees_with_eq_4_12_on_the_pyramid():
    """For n = m + 1 the general rows (null_space_extension) are parallel to eq. 4.12's dG/dsigma on the
    manifold G = 0, so the two give the same rate there (the n = 4 law itself is unchanged)."""
    from cmgphysics.steering import SteeringState, _extended_jacobian_any
    arr = pyramid(1.0)
    s = np.array([0.3, -0.2, 0.5, 0.1])
    for _k in range(300):
        s = s + 1e-2 * steer(EJ, arr, s, np.zeros(3), 0.0, FREE.replace(ej_gain=10.0)).rate
    for tau in rng(6).normal(size=(3, 3)) * 0.3:
        J = arr.jacobian(s)
        state = SteeringState(arr, s, 0.0, FREE)
        np.testing.assert_allclose(_extended_jacobian_any(J, tau, state), steer(EJ, arr, s, tau, 0.0, FREE).rate,
                                   rtol=1e-6, atol=1e-9)


# --------------------------------------------------------------------------- regularized laws

def _sr_gsr_bound(code, J, t, p):
    M = J @ J.T
    lam_min = np.linalg.eigvalsh(M)[0]
    w = p.alpha0 * np.exp(-p.mu * np.linalg.det(M))
    if code == SR:
        return w / (lam_min + w)
    return w * (1 + 2 * p.gsr_eps0) / (lam_min + w * (1 - 2 * p.gsr_eps0))


@pytest.mark.parametrize("key", KEYS)
@pytest.mark.parametrize("code", [SR, GSR, SDA, ODSR, DSEA])
def test_regularized_laws_err_as_documented(key, code):
    """SR, GSR: |tau - J sd| within the bound of their docstrings; SDA: the error is
    alpha/(s_m^2 + alpha) (u_m . tau) u_m; DSEA: along u_m only; o-DSR: lambda E (A W A^T + lambda E)^-1 tau.
    At random and at near-singular states."""
    arr = ARRAYS[key]
    p = SteeringParams(rate_norm_max=1e9)
    h = reference_momentum(arr)
    memory = None
    for i, (sigma, tau) in enumerate(regular_states(arr, 15, 19, floor=0.0) + near_singular_states(arr, 15, 19)):
        t = 0.37 * i
        J = arr.jacobian(sigma)
        res = steer(code, arr, sigma, tau, t, p, memory=memory)
        memory = res.memory
        err = tau - J @ res.rate_unlimited
        U, S, _ = np.linalg.svd(J / h)
        u = U[:, -1]
        if code in (SR, GSR):
            assert np.linalg.norm(err) <= _sr_gsr_bound(code, J, t, p) * np.linalg.norm(tau) * (1 + 1e-9) + 1e-15
        elif code in (SDA, DSEA):
            if S[-2] - S[-1] < 1e-3 * S[0]:
                continue          # u_m not unique
            np.testing.assert_allclose(err - (u @ err) * u, 0.0, atol=1e-9 * np.linalg.norm(tau))
            if code == SDA:
                alpha = p.sda_sv_min ** 2 * np.exp(p.sda_eta * (p.sda_sv_min ** 2 - S[-1] ** 2))
                assert u @ err == pytest.approx(alpha / (S[-1] ** 2 + alpha) * (u @ tau), abs=1e-9 * np.linalg.norm(tau))
        else:
            A = J / h
            lam = p.alpha0 * np.exp(-p.mu * np.linalg.det(A @ A.T))
            W = np.full((arr.n, arr.n), lam)
            np.fill_diagonal(W, 1.0)
            E = np.array(gsr_dither(t, p))
            np.testing.assert_allclose(err, lam * E @ np.linalg.solve(A @ W @ A.T + lam * E, tau),
                                       atol=1e-9 * np.linalg.norm(tau))


# --------------------------------------------------------------------------- rate limit

@pytest.mark.parametrize("key", KEYS)
@pytest.mark.parametrize("code", sorted(LAWS))
def test_every_law_keeps_the_rate_limit_on_every_array(key, code):
    arr = ARRAYS[key]
    if not allowed(code, arr):
        pytest.skip("refused")
    r = rng(arr.n, code, 2)
    memory = None
    for i in range(20):
        sigma = r.uniform(-np.pi, np.pi, arr.n)
        tau = unit(r.normal(size=3)) * 10.0 ** r.uniform(0.5, 3)
        rmax = r.uniform(0.2, 4.0)
        try:
            res = steer(code, arr, sigma, tau, 0.1 * i, SteeringParams(rate_norm_max=rmax), memory=memory)
        except FloatingPointError:
            assert not LAWS[code].robust
            continue
        memory = res.memory
        norm, raw = np.linalg.norm(res.rate), np.linalg.norm(res.rate_unlimited)
        assert norm <= rmax * (1 + 1e-12) and res.limited == (raw > rmax)
        if res.limited:
            np.testing.assert_allclose(res.rate / norm, res.rate_unlimited / raw, atol=1e-12)
        else:
            np.testing.assert_array_equal(res.rate, res.rate_unlimited)
