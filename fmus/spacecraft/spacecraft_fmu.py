"""Spacecraft: rigid body with a CMG array and the Lyapunov attitude law (thesis chapter VI).

Equations (cmgphysics.spacecraft):
    beta_dot  = 1/2 G(beta) omega                                  (eq. 6.1), q = beta, q[1] scalar
    I omega_dot = -omega x (I omega + h_cmg) - torque_cmg          (eq. 6.3b)
    torque_cmd = k bv_e + K omega                                  (eq. 6.5), K = diag(K[1..3])
    V         = k [(b0_e - 1)^2 + bv_e . bv_e] + 1/2 omega^T I omega (eq. 6.4)
where (b0_e, bv_e) is the error quaternion q_target^* (x) q.  With torque_cmg =
torque_cmd, V_dot = -omega^T K omega.  att_error is the principal angle of the
error quaternion.

Integration: classical RK4 with equal internal steps of at most 5 ms over each
communication step.  The CMG inputs are held as a pair: torque_cmg constant and
the momentum ramping with it, h_cmg(t) = h_cmg + torque_cmg (t - t_k), so that
dh/dt is consistent inside the step and |I omega + h_cmg| is conserved as far as
the coupling allows.  No external torque.

Sign convention: torque_cmg is the CMG output torque dh/dt; the body feels
-torque_cmg.  torque_cmd is a request for that same quantity.
"""
import math

import numpy as np
from pythonfmu.default_experiment import DefaultExperiment

from cmgphysics import spacecraft as sc
from fmus.base import CmgSlave, Var

#: largest internal RK4 step, s
MAX_SUBSTEP = 0.005


class Spacecraft(CmgSlave):
    description = "Rigid spacecraft with CMG momentum and the Lyapunov feedback law (Euler parameters)"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=60.0, step_size=0.01)
    INTERFACE = (
        Var("h_cmg", "input", [0.0] * 3, "N.m.s", "CMG array momentum, body frame", (3,)),
        Var("torque_cmg", "input", [0.0] * 3, "N.m", "CMG output torque dh/dt (the body feels its negative)", (3,)),
        Var("q", "output", [1.0, 0.0, 0.0, 0.0], "1", "Euler parameters body -> inertial, q[1] scalar", (4,)),
        Var("omega", "output", [0.0] * 3, "rad/s", "body angular velocity", (3,)),
        Var("torque_cmd", "output", [0.0] * 3, "N.m", "Lyapunov law's CMG torque request (eq. 6.5)", (3,)),
        Var("V", "output", 0.0, "N.m", "Lyapunov function (eq. 6.4)"),
        Var("att_error", "output", 0.0, "rad", "principal angle from the target attitude"),
        Var("I", "parameter", [[15.0, 0, 0], [0, 12.0, 0], [0, 0, 10.0]], "kg.m2", "inertia about the centre of mass",
            (3, 3)),
        Var("q0", "parameter", [1.0, 0.0, 0.0, 0.0], "1", "initial Euler parameters (normalized on use)", (4,)),
        Var("omega0", "parameter", [0.0] * 3, "rad/s", "initial body rate", (3,)),
        Var("q_target", "parameter", [1.0, 0.0, 0.0, 0.0], "1", "target Euler parameters (normalized on use)", (4,)),
        Var("k", "parameter", 2.0, "N.m", "attitude gain k (eq. 6.5)"),
        Var("K", "parameter", [8.0, 7.0, 6.0], "N.m.s", "rate gain, diagonal of K (eq. 6.5)", (3,)),
    )

    def configure(self):
        self.inertia = sc.validate_inertia(self.finite("I"), "I")
        q0 = sc.normalize_quaternion(self.finite("q0"), "q0")
        self.q_target = sc.normalize_quaternion(self.finite("q_target"), "q_target")
        self.inertia_inv = np.linalg.inv(self.inertia)
        self.positive("k")
        self.positive("K", why=" (K positive definite)")
        if not self._initialized:
            self.v["q"][:] = q0
            self.v["omega"][:] = self.finite("omega0")

    def compute_outputs(self):
        q, w = self.v["q"], self.v["omega"]
        qe = sc.error_quaternion(q, self.q_target)
        k = float(self.v["k"])
        self.v["torque_cmd"][:] = sc.control_torque(qe, w, k, self.v["K"])
        self.v["V"][...] = sc.lyapunov(qe, w, self.inertia, k)
        self.v["att_error"][...] = sc.principal_angle(qe)

    def advance(self, t, dt):
        substeps = max(1, math.ceil(dt / MAX_SUBSTEP - 1e-9))
        q, w = sc.propagate(self.inertia, self.inertia_inv, self.v["q"], self.v["omega"],
                            self.v["h_cmg"], self.v["torque_cmg"], dt, substeps)
        self.v["q"][:] = q
        self.v["omega"][:] = w
