"""Per-call cost of the hot physics kernels: numpy on 3x4 matrices against plain floats.

Where numpy's per-call overhead dominates (3-vectors, 3x3 and 3x4 matrices) the
plain-float form is what the FMUs use; this prints both so the choice stays visible.
Run: .venv/bin/python bench/kernels.py
"""
import timeit

import numpy as np

from cmgphysics import measures, pyramid, spacecraft as sc
from cmgphysics.steering import LAWS, SteeringParams, steer


def propagate_numpy(I_inv, beta, H_body, h0, hdot, dt, substeps):
    """The straightforward numpy form of cmgphysics.spacecraft.propagate_momentum (kept for comparison)."""
    hstep = dt / substeps
    y = np.concatenate((beta, H_body))

    def f(t, y):
        H = y[4:]
        w = I_inv @ (H - (h0 + hdot * t))
        return np.concatenate((sc.quat_rate(y[:4], w), -np.cross(w, H)))

    t = 0.0
    for _ in range(substeps):
        y = sc.rk4_step(f, t, y, hstep)
        t += hstep
    return y[:4] / np.linalg.norm(y[:4]), y[4:]


def snm_numpy(J, tau, C=1.0, p=1.0):
    """The numpy form of the scaled null motion law (eqs. 5.3-5.5; what steering.py had before it
    moved to plain floats), kept for comparison."""
    rate_mp = J.T @ np.linalg.solve(J @ J.T, tau)
    N = measures.null_vector(J)
    norm = np.linalg.norm(N)
    det_je = (-1.0) ** (J.shape[1] + 1) * norm
    return rate_mp + C * det_je * np.linalg.norm(rate_mp) ** p * N / norm


def compiled_outputs(sigma, tau, laws=tuple(LAWS), changes: dict | None = None) -> dict:
    """{law code: a call of the compiled SteeringLaw outputs kernel at (sigma, tau)}: the library the built
    SteeringLaw.fmu ships, bound to an in-process slave of each law of ``laws`` with the parameter values
    ``changes`` (kept alive with its call: the kernel points into the slave's arrays)."""
    import os
    from pathlib import Path

    from fmus.kernels import LIBRARY_NAME, SWITCH
    from orchestrator.build import ensure_fmus
    from orchestrator.fmi import unzipped
    fmu = ensure_fmus(Path(__file__).resolve().parent.parent / "build" / "fmus") / "SteeringLaw.fmu"
    library = next(Path(unzipped(fmu), "resources").rglob(LIBRARY_NAME))
    os.environ[SWITCH] = str(library)
    from fmus.steering.steering_fmu import SteeringLaw
    out = {}
    for code in laws:
        slave = SteeringLaw(instance_name=f"bench-{code}")
        vr = {v.name: k for k, v in slave.vars.items()}
        slave.set_integer([vr["law"]], [code])
        for name, value in (changes or {}).items():
            slave.set_real([vr[name]], [value])
        slave.setup_experiment(0.0)
        slave.enter_initialization_mode()
        slave.exit_initialization_mode()
        slave.set_real([vr[f"torque_cmd[{i}]"] for i in (1, 2, 3)] + [vr[f"gimbal_angle[{i}]"] for i in (1, 2, 3, 4)],
                       list(tau) + list(sigma))
        if slave._kernel_outputs() != 0:
            raise RuntimeError(f"law {code}: the compiled kernel declined at the benchmark's state")
        out[code] = lambda slave=slave: slave._kernel_outputs()
    os.environ.pop(SWITCH)
    return out


def best_of(fn, number, repeat=7):
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number


def main():
    I = np.array([[15.0, 0.3, 0.1], [0.3, 12.0, 0.2], [0.1, 0.2, 10.0]])
    I_inv = np.linalg.inv(I)
    beta = np.array([0.7071, 0.7071, 0.0, 0.0])
    H = np.array([0.1, -0.2, 0.3])
    h0, hdot = np.array([0.5, 0.1, -0.2]), np.array([0.3, -0.1, 0.05])
    a = sc.propagate_momentum(I_inv, beta, H, h0, hdot, 0.01, 2)
    b = propagate_numpy(I_inv, beta, H, h0, hdot, 0.01, 2)
    assert np.allclose(a[0], b[0], atol=1e-14) and np.allclose(a[1], b[1], atol=1e-14)
    t_np = best_of(lambda: propagate_numpy(I_inv, beta, H, h0, hdot, 0.01, 2), 500)
    t_pf = best_of(lambda: sc.propagate_momentum(I_inv, beta, H, h0, hdot, 0.01, 2), 500)
    print(f"spacecraft step (10 ms, 2 RK4 substeps): numpy {t_np * 1e6:7.1f} us, plain floats {t_pf * 1e6:7.1f} us, "
          f"ratio {t_np / t_pf:.1f}")
    arr, sigma, tau = pyramid(1.15), np.array([0.3, -0.2, 0.5, 0.1]), np.array([0.2, -0.1, 0.3])
    t_np = best_of(lambda: (arr.momentum(sigma), arr.jacobian(sigma)), 2000)
    t_pf = best_of(lambda: arr.momentum_jacobian(sigma.tolist()), 2000)
    print(f"array momentum and Jacobian: numpy {t_np * 1e6:7.1f} us, plain floats {t_pf * 1e6:7.1f} us, "
          f"ratio {t_np / t_pf:.1f}")
    J = arr.jacobian(sigma)
    assert np.allclose(snm_numpy(J, tau), steer(4, arr, sigma, tau, 0.0, SteeringParams(rate_norm_max=1e9)).rate,
                       atol=1e-13)
    t_np = best_of(lambda: snm_numpy(J, tau), 2000)
    t_pf = best_of(lambda: steer(4, arr, sigma, tau, 0.0, SteeringParams(), J), 2000)
    print(f"scaled null motion law: numpy {t_np * 1e6:7.1f} us (law only), steer() in plain floats "
          f"{t_pf * 1e6:7.1f} us (law, rate limit, m, det J_e), ratio {t_np / t_pf:.1f}")
    compiled = compiled_outputs(sigma, tau)
    for code, law in LAWS.items():
        once = best_of(lambda: steer(code, arr, sigma, tau, 0.0, SteeringParams()), 1, 3)
        number = max(3, min(200, int(0.05 / once)))         # about 50 ms a repeat
        t = best_of(lambda: steer(code, arr, sigma, tau, 0.0, SteeringParams()), number)
        c = best_of(compiled[code], max(3, min(2000, int(0.05 / t * 10))))
        print(f"steering law {code} {law.name}: {t * 1e6:9.1f} us per call in Python, {c * 1e6:7.1f} us compiled "
              f"(the SteeringLaw FMU's kernel: the law, its rate limit, m, det J_e and the torque)")


if __name__ == "__main__":
    main()
