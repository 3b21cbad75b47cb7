"""CmgArray: a CMG array driven by gimbal rate commands; CmgArray itself is the 4-CMG pyramid (thesis
Fig. 2), CmgArray_<key> the array of another geometry (pyramid3..6, box, roof4, roof6: `cmgsim build
--array KEY`).

Equations (thesis eqs. 2.1-2.5b):
    h(sigma)   = sum_i h_i (a_i cos sigma_i + b_i sin sigma_i)       array momentum, body frame
    torque     = J(sigma) sigma_dot,  J = dh/dsigma                   CMG output torque = dh/dt
The pyramid's gimbal i sits at phi_i = (i-1) 90 deg, theta_i = skew_angle; every geometry's table of
units (gimbal axis, spin axis at sigma = 0) is in the FMU's documentation ("The array") and in its
model description's VendorAnnotations (Tool "cmgsim").

Failures: a gimbal with failed[i] true holds its angle; its rate is zero whatever
is commanded (from the step in which the flag is seen).

Gimbal rate loop: each commanded rate is first clipped to +-gimbal_rate_max
(the hardware limit).  With gimbal_bandwidth = 0 the gimbal follows the clipped
command at once (ideal rate tracking: gimbal_rate and torque then depend directly
on gimbal_rate_cmd); with gimbal_bandwidth = b > 0 the rate obeys the first-order
loop d(rate)/dt = b (clipped command - rate).  Both are integrated exactly over a
communication step with the command held.

Sign convention: `torque` is the torque the array produces (dh/dt, the thesis's
CMG output torque); the torque it exerts on the spacecraft is -torque.
"""

import math

from pythonfmu.default_experiment import DefaultExperiment

from cmgphysics import linalg
from cmgphysics.kinematics import DEFAULT_GEOMETRY
from fmus import kernels
from fmus.base import CmgSlave, Var, geometry_parameters, geometry_text, geometry_variants


def interface(geometry) -> tuple[Var, ...]:
    """The variables of the array of a cmgphysics.kinematics.Geometry (its n sets the vector sizes)."""
    n = geometry.n
    return (
        Var("gimbal_rate_cmd", "input", [0.0] * n, "rad/s", "commanded gimbal rates", (n,)),
        Var("failed", "input", [False] * n, "1", "gimbal i has failed: it holds its angle", (n,), kind="Boolean",
            optional=True),
        Var("gimbal_angle", "output", [0.0] * n, "rad", "gimbal angles sigma_i", (n,)),
        Var("gimbal_rate", "output", [0.0] * n, "rad/s", "actual gimbal rates (after limit and rate loop)", (n,),
            depends=("gimbal_rate_cmd", "failed")),
        Var("h", "output", [0.0] * 3, "N.m.s", "array angular momentum, body frame (eq. 2.4)", (3,)),
        Var("torque", "output", [0.0] * 3, "N.m",
            "CMG output torque dh/dt = J sigma_dot (eq. 2.5b); the torque on the spacecraft is its negative", (3,),
            depends=("gimbal_rate_cmd", "failed")),
        *geometry_parameters(geometry),
        Var("gimbal_angle0", "parameter", [0.0] * n, "rad", "initial gimbal angles", (n,)),
        Var("gimbal_rate_max", "parameter", 4.0, "rad/s", "per-gimbal rate limit (hardware)", low=0.0, strict=True),
        Var("gimbal_bandwidth", "parameter", 0.0, "rad/s", "bandwidth of the gimbal rate loop; 0 = ideal tracking",
            low=0.0),
    )


def _description(geometry) -> str:
    return f"{geometry_text(geometry)} array: gimbal angles, momentum and output torque from gimbal rate commands"


class CmgArray(CmgSlave):
    GEOMETRY = DEFAULT_GEOMETRY
    description = _description(DEFAULT_GEOMETRY)
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=4.0, step_size=0.01)
    INTERFACE = interface(DEFAULT_GEOMETRY)

    def configure(self):
        self.array = self.geometry_array()
        self._rate_max = float(self.checked("gimbal_rate_max"))
        self._bandwidth = float(self.checked("gimbal_bandwidth", why=" (0 = ideal rate tracking)"))
        if not self._initialized:
            self.v["gimbal_angle"][:] = self.finite("gimbal_angle0")
            self.v["gimbal_rate"][:] = 0.0
        self.bind_kernels(self._kernel_context)

    def _kernel_context(self):
        """The compiled kernels' context on this instance's arrays (fmus.kernels.ArrayCtx), and the arrays
        made for it."""
        fields, keep = kernels.array_fields(self.array)
        v, p = self.v, kernels.pointer
        return kernels.ArrayCtx(rate_max=self._rate_max, bandwidth=self._bandwidth, rate_cmd=p(v["gimbal_rate_cmd"]),
                                failed=p(v["failed"]), angle=p(v["gimbal_angle"]), rate=p(v["gimbal_rate"]),
                                h=p(v["h"]), torque=p(v["torque"]), **fields), keep

    def _commanded(self) -> list[float]:
        lim = self._rate_max
        return [0.0 if f else min(max(c, -lim), lim)
                for c, f in zip(self.v["gimbal_rate_cmd"].tolist(), self.v["failed"].tolist())]

    def compute_outputs(self):
        if self._bandwidth == 0:
            rate = self._commanded()
            self.v["gimbal_rate"][:] = rate
        else:
            self.v["gimbal_rate"][self.v["failed"]] = 0.0
            rate = self.v["gimbal_rate"].tolist()
        h, J = self.array.momentum_jacobian(self.v["gimbal_angle"].tolist())
        self.v["h"][:] = h
        self.v["torque"][:] = linalg.matvec(J, rate)

    def state(self):
        return {"gimbal_angle": self.v["gimbal_angle"], "gimbal_rate": self.v["gimbal_rate"]}

    def advance(self, t, dt):
        c = self._commanded()
        b = self._bandwidth
        angle = self.v["gimbal_angle"]
        if b == 0:
            angle[:] = [a + r * dt for a, r in zip(angle.tolist(), c)]
            self.v["gimbal_rate"][:] = c
        else:
            r0 = [0.0 if f else r for r, f in zip(self.v["gimbal_rate"].tolist(), self.v["failed"].tolist())]
            decay = math.exp(-b * dt)
            angle[:] = [a + (ci * dt + (r - ci) * (1.0 - decay) / b) for a, ci, r in zip(angle.tolist(), c, r0)]
            self.v["gimbal_rate"][:] = [ci + (r - ci) * decay for ci, r in zip(c, r0)]


#: the slave of each geometry (CmgArray_roof6 ...), by key and by name (fmus.base.geometry_variants)
slave_for, __getattr__ = geometry_variants(CmgArray, interface, _description)
