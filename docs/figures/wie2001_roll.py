"""Wie, Bailey and Heiberg 2001's roll: cmgsim's FMU runs against the paper's controller as restated.

Reproduces docs/figures/wie2001_roll.png and the left column of the table in docs/steering_benchmark.md
(section "Wie, Bailey and Heiberg 2001"):

    python docs/figures/wie2001_roll.py            # from the project root, in its venv

The paper's loop is the controller of the public recreation the section cites, as it states it
(without its integral term, whose one-off reset changes the 1 deg settling times by < 0.01 s):
tau = -J {2k sat_L(e) + c omega}, k = omega_n^2 + 2 zeta omega_n / T, c = 2 zeta omega_n + 1/T,
L_i = (c / 2k) min(sqrt(4 a_i |e_i|), 10 deg/s), a_i = 0.4 x 1000 / J_ii, and the CMG torque
u = -tau - omega x h, steered by cmgphysics' GSR (law 2) with the rates scaled by their largest
(<= 2 rad/s), stepped at the scenarios' 10 ms.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from cmgphysics import linalg, spacecraft as sc
from cmgphysics.kinematics import pyramid
from cmgphysics.scoring import settling_time
from cmgphysics.steering import SteeringParams, steer

ROOT = Path(__file__).resolve().parents[2]
H = 1000.0
ARRAY = pyramid(H, math.degrees(math.acos(0.6)))          # beta = 53.13 deg
J = np.diag([21400.0, 20100.0, 5000.0])
Q_F = np.array([math.sqrt(0.84), 0.4, 0.0, 0.0])          # the paper's (0.4, 0, 0, sqrt(0.84)), scalar first
STARTS = {"zero": (0.0, 0.0, 0.0, 0.0), "singular": (90.0, 0.0, -90.0, 0.0)}


def restated_controller(omega_n=3.0, zeta=0.9, T=10.0, slew=math.radians(10.0)):
    k = omega_n ** 2 + 2 * zeta * omega_n / T
    c = 2 * zeta * omega_n + 1 / T
    a = 0.4 * 1000.0 / np.diag(J)

    def torque(qe, w, h):
        e = qe[1:] * (1.0 if qe[0] >= 0 else -1.0)
        limit = (c / (2 * k)) * np.minimum(np.sqrt(4 * a * np.abs(e)), slew)
        body = -J @ (2 * k * np.clip(e, -limit, limit) + c * w)      # torque on the body
        return -body - np.cross(w, h)                                # the CMG output torque asked for
    return torque


def restated_run(sigma0_deg, t_end=15.0, dt=0.01):
    """(t, attitude error deg, omega_x deg/s, h_x, m_rel) of the restated loop."""
    params = SteeringParams(rate_norm_max=1e9, alpha0=0.01 * H ** 2, mu=10 / H ** 6)
    ctrl = restated_controller()
    s = np.radians(sigma0_deg)
    q, w = np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3)
    h, _ = ARRAY.momentum_jacobian(s.tolist())
    H_body = np.array(h)
    J_inv = np.linalg.inv(J)
    rows = []
    for i in range(int(round(t_end / dt)) + 1):
        t = i * dt
        qe = sc.error_quaternion(q, Q_F)
        h, jac = ARRAY.momentum_jacobian(s.tolist())
        h = np.array(h)
        res = steer(2, ARRAY, s, ctrl(qe, w, h), t, params, jac)
        rate = res.rate * min(1.0, 2.0 / max(np.abs(res.rate).max(), 1e-300))
        rows.append((t, math.degrees(sc.principal_angle(qe)), math.degrees(w[0]), h[0], res.m / H ** 3))
        h_dot = np.array(linalg.matvec(jac, rate.tolist()))
        q, H_body = sc.propagate_momentum(J_inv, q, H_body, h, h_dot, dt, 4)
        s = s + rate * dt
        w = J_inv @ (H_body - np.array(ARRAY.momentum_jacobian(s.tolist())[0]))
    return np.array(rows)


def settle(t, err_deg, band_deg):
    """cmgphysics.scoring.settling_time of an error in degrees."""
    return settling_time(t, np.radians(err_deg), math.radians(band_deg))


def main():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from orchestrator.plots import save_figure
    from orchestrator.results import column
    from orchestrator.run import run_scenario
    fig, ax = plt.subplots(2, 2, figsize=(10, 6.5), sharex=True)
    for (name, s0), colour in zip(STARTS.items(), ("C0", "C3")):
        res = run_scenario(ROOT / f"scenarios/wie2001_roll_{name}.toml", out_dir=Path(f"out/wie2001_{name}"),
                           figures=False, compare_reference=False)
        c, d = res.columns, res.data
        t = d[:, 0]
        label = "sigma0 = 0" if name == "zero" else "sigma0 = (90, 0, -90, 0) deg"
        ours = (np.degrees(column(c, d, "spacecraft.att_error")), np.degrees(column(c, d, "spacecraft.omega")[:, 0]),
                column(c, d, "cmg.h")[:, 0], column(c, d, "steering.m") / H ** 3)
        o = restated_run(s0)
        theirs = (o[:, 1], o[:, 2], o[:, 3], o[:, 4])
        for a, x, y in zip(ax.flat, ours, theirs):
            plot = a.semilogy if a is ax[1, 1] else a.plot
            plot(t, np.maximum(x, 1e-6) if a is ax[1, 1] else x, colour, label=f"cmgsim, {label}")
            plot(o[:, 0], np.maximum(y, 1e-6) if a is ax[1, 1] else y, colour, ls="--", lw=1,
                 label=f"paper's controller (as restated), {label}")
        print(f"{name}: restated loop: peak roll rate {o[:, 2].max():.2f} deg/s at {o[o[:, 2].argmax(), 0]:.2f} s; "
              f"within 1 / 0.1 deg at {settle(o[:, 0], o[:, 1], 1.0)} / {settle(o[:, 0], o[:, 1], 0.1)} s; "
              f"final error {o[-1, 1]:.2g} deg; h_x after 1 s {o[100, 3]:.0f} N.m.s; "
              f"min m_rel {o[:, 4].min():.3g} at {o[o[:, 4].argmin(), 0]:.2f} s")
        print(f"{name}: cmgsim: peak roll rate {ours[1].max():.2f} deg/s; within 1 / 0.1 deg at "
              f"{settle(t, ours[0], 1.0)} / {settle(t, ours[0], 0.1)} s; final error {ours[0][-1]:.2g} deg")
    for a, ylabel in zip(ax.flat, ("attitude error, deg", "roll rate omega_x, deg/s", "array momentum h_x, N.m.s",
                                   "m_rel = m / h^3")):
        a.set_ylabel(ylabel)
        a.grid(alpha=0.3)
        a.set_xlim(0, 15)
    for bound in (3200.0, 2000.0):       # the roll rates the envelope allows from each start
        ax[0, 1].axhline(math.degrees(bound / J[0, 0]), color="k", lw=0.6, ls=":")
    for bound in (-3200.0, -1200.0):
        ax[1, 0].axhline(bound, color="k", lw=0.6, ls=":")
    ax[1, 0].set_xlabel("t, s")
    ax[1, 1].set_xlabel("t, s")
    ax[0, 0].legend(fontsize=7)
    fig.suptitle("Wie, Bailey and Heiberg 2001: 47.16 deg roll, GSR, beta 53.13 deg, 1000 N.m.s per CMG", fontsize=10)
    save_figure(fig, ROOT / "docs/figures/wie2001_roll.png")


if __name__ == "__main__":
    main()
