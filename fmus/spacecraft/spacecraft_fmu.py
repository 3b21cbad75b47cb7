"""Spacecraft: rigid body with a CMG array and the Lyapunov attitude law (thesis chapter VI).

Equations (thesis chapter VI):
    beta_dot  = 1/2 G(beta) omega                                  (eq. 6.1), q = beta, q[1] scalar
    I omega_dot = -omega x (I omega + h_cmg) - torque_cmg + torque_ext   (eq. 6.3b, external torque added)
    torque_cmd = k bv_e + K omega_e                                (eq. 6.5), K = diag(K[1..3])
    V         = k [(b0_e - 1)^2 + bv_e . bv_e] + 1/2 omega_e^T I omega_e (eq. 6.4)
where (b0_e, bv_e) is the error quaternion q_t^* (x) q and omega_e = omega -
R(beta_e)^T omega_target the rate error.  The target q_t is the parameter q_target
unless the input q_target_cmd is driven (non-zero); omega_target (target axes)
goes with q_target_cmd only.  For a fixed target (omega_target = 0) this is the
thesis's law: with torque_cmg = torque_cmd and no external torque, V_dot =
-omega^T K omega.  att_error is the principal angle of the error quaternion.

Integration, in momentum form: the state is the total angular momentum in body
axes, H = I omega + h_cmg (eq. 6.2), with dH/dt = torque_ext - omega x H, and the
rate follows from the momentum split omega = I^-1 (H - h_cmg).  With an external
torque the same RK4 stages integrate its inertial impulse, output as impulse_ext:
R(q) H - R(q0) H0 = impulse_ext to the integrator's accuracy.
Over a communication step the CMG inputs are held as a pair: torque_cmg constant
and the momentum ramping with it, h_cmg(t) = h_cmg + torque_cmg (t - t_k).
Classical RK4 with equal internal steps of at most 5 ms.  Without an external
torque |H| is conserved to the integrator's accuracy however the CMG momentum that arrives at the next
communication point differs from the ramp (the coupling error goes into omega,
not into the momentum), and omega, torque_cmd and V follow the h_cmg input
directly (declared as direct feedthrough).  H0 = I omega0 + h_cmg(t0).

Sign convention: torque_cmg is the CMG output torque dh/dt; the body feels
-torque_cmg.  torque_cmd is a request for that same quantity.
"""
import math

import numpy as np
from pythonfmu.default_experiment import DefaultExperiment

from cmgphysics import linalg, spacecraft as sc
from cmgphysics.spacecraft import SpacecraftModel
from fmus import kernels
from fmus.base import CmgSlave, ModelError, Var

#: largest internal RK4 step, s
MAX_SUBSTEP = 0.005


class Spacecraft(CmgSlave):
    description = "Rigid spacecraft with CMG momentum and the Lyapunov feedback law (Euler parameters)"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=60.0, step_size=0.01)
    INTERFACE = (
        Var("h_cmg", "input", [0.0] * 3, "N.m.s", "CMG array momentum, body frame: connect it, the body rate "
            "follows it (omega = I^-1 (H - h_cmg))", (3,)),
        Var("torque_cmg", "input", [0.0] * 3, "N.m", "CMG output torque dh/dt (the body feels its negative); it "
            "only shapes h_cmg's ramp within a step: connected without h_cmg it turns the body by nothing but a "
            "step-size artefact", (3,)),
        Var("torque_ext", "input", [0.0] * 3, "N.m", "external (disturbance) torque on the body, body frame, held "
            "over each step; the total momentum in inertial axes then changes by impulse_ext", (3,), optional=True),
        Var("q_target_cmd", "input", [0.0] * 4, "1", "commanded target attitude, Euler parameters (normalized on "
            "use), for a host driving a tracking profile; all zero (the start value): no command, the target is the "
            "parameter q_target, which must otherwise stay at its start value 1, 0, 0, 0", (4,), optional=True),
        Var("omega_target", "input", [0.0] * 3, "rad/s", "rate of the commanded target, in target axes: the law "
            "damps omega - R(q_e)^T omega_target; only with q_target_cmd (the parameter q_target is fixed)", (3,),
            optional=True),
        Var("q", "output", [1.0, 0.0, 0.0, 0.0], "1", "Euler parameters body -> inertial, q[1] scalar", (4,)),
        Var("omega", "output", [0.0] * 3, "rad/s", "body angular velocity I^-1 (H - h_cmg)", (3,),
            depends=("h_cmg",)),
        Var("torque_cmd", "output", [0.0] * 3, "N.m", "Lyapunov law's CMG torque request (eq. 6.5), on the rate "
            "error omega - R(q_e)^T omega_target", (3,), depends=("h_cmg", "q_target_cmd", "omega_target")),
        Var("V", "output", 0.0, "N.m", "Lyapunov function (eq. 6.4) of the attitude and rate errors",
            depends=("h_cmg", "q_target_cmd", "omega_target")),
        Var("att_error", "output", 0.0, "rad", "principal angle from the target attitude", depends=("q_target_cmd",)),
        Var("impulse_ext", "output", [0.0] * 3, "N.m.s", "inertial angular impulse of torque_ext since the start, "
            "integral of R(q) torque_ext dt: R(q) (I omega + h_cmg) has changed by this since the start", (3,)),
        Var("I", "parameter", [[15.0, 0, 0], [0, 12.0, 0], [0, 0, 10.0]], "kg.m2", "inertia about the centre of mass",
            (3, 3)),
        Var("q0", "parameter", [1.0, 0.0, 0.0, 0.0], "1", "initial Euler parameters (normalized on use)", (4,)),
        Var("omega0", "parameter", [0.0] * 3, "rad/s", "initial body rate", (3,)),
        Var("q_target", "parameter", [1.0, 0.0, 0.0, 0.0], "1", "target Euler parameters (normalized on use), fixed "
            "(thesis); a host that drives the input q_target_cmd leaves this at its start value", (4,)),
        Var("k", "parameter", 2.0, "N.m", "attitude gain k (eq. 6.5)", low=0.0, strict=True, tunable=True),
        Var("K", "parameter", [8.0, 7.0, 6.0], "N.m.s", "rate gain, diagonal of K (eq. 6.5)", (3,), low=0.0, strict=True,
            tunable=True),
    )

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._H = np.zeros(3)      # where H lives once initialization has ended (the compiled kernels point here)
        self.H = None

    def configure(self):
        self.checked("k")
        self.checked("K", why=" (K positive definite)")
        # SpacecraftModel checks that I is symmetric positive definite and normalizes q_target
        self.body = SpacecraftModel(self.finite("I").copy(), float(self.v["k"]), self.v["K"].copy(),
                                    self.finite("q_target").copy())
        # the target's one source: q_target_cmd when driven, else this parameter (compute_outputs refuses both)
        self._q_target_given = not np.array_equal(self.v["q_target"], self._vars_by_name["q_target"].start)
        self.inertia_inv = np.linalg.inv(self.body.inertia)
        self._inertia_inv_rows = self.inertia_inv.tolist()
        self.q0 = sc.normalize_quaternion(self.finite("q0"), "q0")
        self.omega0 = self.finite("omega0").copy()
        with np.errstate(over="ignore", invalid="ignore"):
            energy = 0.5 * self.omega0 @ self.body.inertia @ self.omega0
        if not math.isfinite(energy):
            raise ModelError(f"omega0 = {self.omega0.tolist()} is too large: the kinetic energy 1/2 omega0^T I "
                             f"omega0 overflows")
        if not self._initialized:
            self.v["q"][:] = self.q0
            self.H = None     # total momentum, body axes: set when initialization ends
        self._kernel_ctx = None
        self.bind_kernels(self._kernel_context)

    def _kernel_context(self):
        """The compiled kernels' context on this instance's arrays (fmus.kernels.SpacecraftCtx), and the arrays
        made for it."""
        body, v, p = self.body, self.v, kernels.pointer
        made = dict(inertia=body.inertia, inertia_inv=self.inertia_inv, K=body.K, q_target=body.q_target,
                    omega0=self.omega0)
        keep = {name: kernels.floats(x) for name, x in made.items()}
        self._kernel_ctx = kernels.SpacecraftCtx(
            k=float(body.k), max_substep=MAX_SUBSTEP, H=p(self._H), started=int(self.H is not None),
            **{name: p(x) for name, x in keep.items()},
            **{name: p(v[name]) for name in ("h_cmg", "torque_cmg", "torque_ext", "q_target_cmd", "omega_target",
                                             "q", "omega", "torque_cmd", "V", "att_error")},
            impulse=p(v["impulse_ext"]))
        return self._kernel_ctx, keep.values()

    def _set_H(self, H):
        """H becomes the given momentum (None: not yet initialized), in the array the kernels point to."""
        if H is None:
            self.H = None
        else:
            self._H[:] = H
            self.H = self._H
        if self._kernel_ctx is not None:
            self._kernel_ctx.started = int(H is not None)

    def start(self):
        self._set_H(self.body.inertia @ self.omega0 + self.v["h_cmg"])
        self.v["impulse_ext"][:] = 0.0

    def state(self):
        return {"q": self.v["q"], "H": self.H, "impulse_ext": self.v["impulse_ext"]}

    def internal_state(self):
        return {"H": None if self.H is None else self.H.tolist()}

    def restore_internal_state(self, state):
        self._set_H(state["H"])

    def target(self):
        """The target attitude and rate now: (q_target_cmd normalized, omega_target) when q_target_cmd is
        driven, else (the parameter q_target, None); ModelError when both or omega_target alone are given."""
        cmd, rate = self.v["q_target_cmd"], self.v["omega_target"]
        if any(cmd.tolist()):
            if self._q_target_given:
                raise ModelError(f"q_target_cmd = {cmd.tolist()} is driven and the parameter q_target = "
                                 f"{self.v['q_target'].tolist()} is set too: give the target by one of them "
                                 f"(leave q_target at 1, 0, 0, 0, or q_target_cmd at 0)")
            return sc.normalize_quaternion(cmd, "q_target_cmd"), rate
        if any(rate.tolist()):
            raise ModelError(f"omega_target = {rate.tolist()} needs a moving target: drive q_target_cmd with it "
                             f"(the parameter q_target is a fixed target)")
        return self.body.q_target, None

    def compute_outputs(self):
        q, w = self.v["q"], self.v["omega"]
        if self.H is None:
            w[:] = self.omega0
        else:
            w[:] = linalg.matvec(self._inertia_inv_rows, [H - h for H, h in zip(self.H.tolist(),
                                                                              self.v["h_cmg"].tolist())])
        body = self.body
        qe, we = sc.tracking_error(q, w, *self.target())
        self.v["torque_cmd"][:] = sc.control_torque(qe, we, body.k, body.K)
        self.v["V"][...] = sc.lyapunov(qe, we, body.inertia, body.k)
        self.v["att_error"][...] = sc.principal_angle(qe)

    def advance(self, t, dt):
        substeps = max(1, math.ceil(dt / MAX_SUBSTEP - 1e-9))
        q, H, impulse = sc.propagate_disturbed(self.inertia_inv, self.v["q"], self.H, self.v["h_cmg"],
                                               self.v["torque_cmg"], self.v["torque_ext"], dt, substeps)
        self.v["q"][:] = q
        self.H[:] = H
        self.v["impulse_ext"] += impulse
