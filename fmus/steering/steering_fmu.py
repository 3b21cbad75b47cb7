"""SteeringLaw: gimbal rate commands from a torque request (thesis chapters IV-V).

    gimbal_rate_cmd = law(J(gimbal_angle), torque_cmd, t), then scaled so that
                      |gimbal_rate_cmd|_2 <= rate_norm_max (direction kept)
    torque_out      = J(gimbal_angle) gimbal_rate_cmd      (what the command delivers)
    m               = sqrt(det(J J^T))                       (eq. 4.3)
    det_Je          = det of the law's extended Jacobian: [J; dG/dsigma] for
                      law 3 (eq. 4.12), [J; N^T] with unit N otherwise (eq. 5.3b, |det| = m)

Laws (parameter `law`): 0 pseudoinverse (eq. 2.6), 1 sr_inverse (eq. 4.5),
2 gsr_inverse (Wie), 3 extended_jacobian (eqs. 4.9-4.13), 4 scaled_null_motion
(the thesis's proposal, eqs. 5.3-5.5, with psi = C det(J_e) |J+ tau|^p and unit
N), 5 local_gradient.  SR and GSR use alpha0 and mu; the GSR dither runs on the
communication time.

Failed gimbals (input failed[i]) get a zero command and the law steers the
others.  With three working gimbals there is no null space: the pseudoinverse,
the extended Jacobian, the scaled null motion and the local gradient laws all
become the plain inverse J^-1 (det_Je = det J), SR and GSR stay regularized;
every internal singularity of the 3-CMG array is then unavoidable.

The outputs are direct feedthrough: they are computed from the inputs present
when they are read.  The flight software carries its own model of the hardware
(h_wheel, skew_angle), which may differ from the CmgArray's.

Sign convention: torque_cmd and torque_out are CMG output torques (dh/dt); the
torque on the spacecraft is their negative.
"""
import numpy as np
from pythonfmu.default_experiment import DefaultExperiment

from cmgphysics import small
from cmgphysics.kinematics import PYRAMID_SKEW_DEG, pyramid
from cmgphysics.steering import SteeringParams, resolve_law, steer
from fmus.base import CmgSlave, ModelError, Var

N = 4
IN = ("torque_cmd", "gimbal_angle", "failed")


class SteeringLaw(CmgSlave):
    description = "CMG steering law (pseudoinverse, SR, GSR, extended Jacobian, scaled null motion, local gradient)"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=4.0, step_size=0.01)
    INTERFACE = (
        Var("torque_cmd", "input", [0.0] * 3, "N.m", "requested CMG output torque dh/dt, body frame", (3,)),
        Var("gimbal_angle", "input", [0.0] * N, "rad", "measured gimbal angles", (N,)),
        Var("failed", "input", [False] * N, "1", "gimbal i has failed: steer with the others", (N,),
            kind="Boolean"),
        Var("gimbal_rate_cmd", "output", [0.0] * N, "rad/s", "commanded gimbal rates", (N,), depends=IN),
        Var("m", "output", 0.0, "1", "manipulability sqrt(det(J J^T)) (eq. 4.3) of the working gimbals, "
            "in units of h_wheel^3", depends=("gimbal_angle", "failed")),
        Var("det_Je", "output", 0.0, "1", "determinant of the law's extended Jacobian (eq. 4.12 or 5.3b)",
            depends=IN),
        Var("torque_out", "output", [0.0] * 3, "N.m", "torque the command delivers, J gimbal_rate_cmd", (3,),
            depends=IN),
        Var("law", "parameter", 4, "1", "steering law: 0 pseudoinverse, 1 sr_inverse, 2 gsr_inverse, "
            "3 extended_jacobian, 4 scaled_null_motion, 5 local_gradient", kind="Integer"),
        Var("C", "parameter", 1.0, "1", "scaled null motion gain C (eq. 5.5)"),
        Var("p", "parameter", 1.0, "1", "scaled null motion exponent p (eq. 5.5)"),
        Var("alpha0", "parameter", 0.01, "1", "SR/GSR weight alpha0 (eq. 4.5)"),
        Var("mu", "parameter", 10.0, "1", "SR/GSR decay mu (eq. 4.5)"),
        Var("rate_norm_max", "parameter", 4.0, "rad/s", "limit on |gimbal_rate_cmd|_2"),
        Var("h_wheel", "parameter", [1.0] * N, "N.m.s", "wheel momentum of each unit (model of the hardware)", (N,)),
        Var("skew_angle", "parameter", float(np.deg2rad(PYRAMID_SKEW_DEG)), "rad", "pyramid skew angle"),
    )

    def configure(self):
        code = int(self.v["law"])
        try:
            self.law = resolve_law(code)
        except ValueError as exc:
            raise ModelError(f"law = {code}: {exc}") from None
        hw = self.positive("h_wheel")
        self.positive("rate_norm_max")
        for name in ("alpha0", "mu"):       # alpha = alpha0 exp(-mu det(J J^T)) >= 0, largest at a singularity
            self.positive(name, allow_zero=True, why=" (SR/GSR weight alpha0 exp(-mu det(J J^T)))")
        for name in ("C", "p", "skew_angle"):
            self.finite(name)
        self.array = pyramid(hw.copy(), float(np.rad2deg(self.v["skew_angle"])))
        self.params = SteeringParams(rate_norm_max=float(self.v["rate_norm_max"]), C=float(self.v["C"]),
                                     p=float(self.v["p"]), alpha0=float(self.v["alpha0"]), mu=float(self.v["mu"]))

    def compute_outputs(self):
        failed = self.v["failed"]
        if failed.any():
            working = ~failed
            array, sigma = self.array.subset(working), self.v["gimbal_angle"][working]
        else:
            working, array, sigma = slice(None), self.array, self.v["gimbal_angle"]
        J = array.momentum_jacobian(sigma.tolist())[1]
        res = steer(self.law, array, sigma, self.v["torque_cmd"], self._time, self.params, J)
        cmd = self.v["gimbal_rate_cmd"]
        cmd[:] = 0.0
        cmd[working] = res.rate
        self.v["torque_out"][:] = small.matvec(J, res.rate.tolist())
        self.v["m"][...] = res.m
        self.v["det_Je"][...] = res.det_je

    def advance(self, t, dt):
        pass  # stateless: the outputs follow the inputs and the time
