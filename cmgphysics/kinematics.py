"""Kinematics of a single-gimbal CMG array and of its planar-arm analog.

Both systems are sums of rotating vectors, each turning about its own fixed axis:

    f(sigma) = sum_i w_i (a_i cos sigma_i + b_i sin sigma_i)

For a CMG array (thesis eqs. 2.1-2.5b) f is the array momentum h, w_i the wheel
momentum h_i, a_i the momentum axis at sigma_i = 0 and b_i = g_i x a_i, where g_i
is the gimbal axis.  For the planar n-link arm (eqs. 2.7-2.11b) f is the
end-effector position, w_i the link length L_i, a_i = x and b_i = y (the link
angles theta_i are absolute, as in eq. 2.7).

Column i of the Jacobian depends on sigma_i only and its derivative with
respect to sigma_i is minus the i-th element vector.  The gradient-based steering
laws and the singularity analysis rely on this and work for both systems.

Units: SI, radians.  Momentum in N.m.s, torque in N.m.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

#: Skew angle of the standard pyramid, deg, as the thesis gives it.  The exact acos(1/sqrt(3)) is
#: 54.7356 deg; docs/theory.md's four-decimal reference numbers (1.1547, 3.1547, 3.2660) are for that angle.
PYRAMID_SKEW_DEG = 54.74


@dataclass(frozen=True)
class RotorArray:
    """A sum of rotating vectors f(sigma) = sum_i w_i (a_i cos sigma_i + b_i sin sigma_i).

    Attributes
    ----------
    a, b : ndarray, shape (dim, n)
        Element directions at sigma_i = 0 and at sigma_i = 90 deg (unit columns).
    w : ndarray, shape (n,)
        Element magnitudes (wheel momentum h_i in N.m.s, or link length L_i in m).
    axes : ndarray, shape (dim, n) or None
        Rotation axes (gimbal axes g_i for a CMG array; None for the planar arm).
    """

    a: np.ndarray
    b: np.ndarray
    w: np.ndarray
    axes: np.ndarray | None = None
    name: str = field(default="array", compare=False)

    def __post_init__(self):
        a, b, w = (np.asarray(x, dtype=float) for x in (self.a, self.b, self.w))
        if a.ndim != 2 or a.shape != b.shape:
            raise ValueError(f"a and b must be (dim, n) arrays of equal shape, got {a.shape} and {b.shape}")
        if w.shape != (a.shape[1],):
            raise ValueError(f"w must have one entry per element ({a.shape[1]}), got shape {w.shape}")
        if not np.all(np.isfinite(w)) or np.any(w <= 0):
            bad = int(np.flatnonzero(~(np.isfinite(w) & (w > 0)))[0])
            raise ValueError(f"element magnitude w[{bad + 1}] = {w[bad]!r} must be finite and positive")
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)
        object.__setattr__(self, "w", w)
        if self.axes is not None:
            object.__setattr__(self, "axes", np.asarray(self.axes, dtype=float))
        # (w_i, a_i, b_i) as plain floats, for momentum_jacobian
        object.__setattr__(self, "_elements", tuple(zip(w.tolist(), a.T.tolist(), b.T.tolist())))

    @property
    def n(self) -> int:
        """Number of elements (gimbals or links)."""
        return self.a.shape[1]

    @property
    def dim(self) -> int:
        """Dimension of the operational space (3 for momentum, 2 for the planar arm)."""
        return self.a.shape[0]

    def element_directions(self, sigma) -> np.ndarray:
        """Unit vectors hhat_i(sigma_i), shape (dim, n) (momentum axes of eq. 2.2)."""
        s = np.asarray(sigma, dtype=float)
        return self.a * np.cos(s) + self.b * np.sin(s)

    def torque_axes(self, sigma) -> np.ndarray:
        """Unit vectors t_i = d hhat_i / d sigma_i = g_i x hhat_i, shape (dim, n) (eq. 2.3)."""
        s = np.asarray(sigma, dtype=float)
        return self.b * np.cos(s) - self.a * np.sin(s)

    def momentum(self, sigma) -> np.ndarray:
        """f(sigma): array momentum h (eq. 2.4) or end-effector position (eq. 2.10)."""
        return self.element_directions(sigma) @ self.w

    def jacobian(self, sigma) -> np.ndarray:
        """J = df/dsigma, shape (dim, n) (eq. 2.5b / 2.11b); column i is w_i t_i."""
        return self.torque_axes(sigma) * self.w

    def momentum_jacobian(self, sigma) -> tuple[list[float], list[list[float]]]:
        """f(sigma) and J(sigma) of one configuration as plain floats (a list, and a list of rows).

        The same quantities as :meth:`momentum` and :meth:`jacobian`, for the per-step paths of
        the FMUs, where numpy's per-call overhead would cost more than the arithmetic.
        """
        dim = self.a.shape[0]
        if dim == 3:    # the CMG array, written out
            h0 = h1 = h2 = 0.0
            J0, J1, J2 = [], [], []
            for (w, (a0, a1, a2), (b0, b1, b2)), s in zip(self._elements, sigma):
                c, sn = w * math.cos(s), w * math.sin(s)
                h0 += a0 * c + b0 * sn
                h1 += a1 * c + b1 * sn
                h2 += a2 * c + b2 * sn
                J0.append(b0 * c - a0 * sn)
                J1.append(b1 * c - a1 * sn)
                J2.append(b2 * c - a2 * sn)
            return [h0, h1, h2], [J0, J1, J2]
        h = [0.0] * dim
        J = [[0.0] * len(self._elements) for _ in range(dim)]
        for i, ((w, a, b), s) in enumerate(zip(self._elements, sigma)):
            c, sn = math.cos(s), math.sin(s)
            for r in range(dim):
                h[r] += w * (a[r] * c + b[r] * sn)
                J[r][i] = w * (b[r] * c - a[r] * sn)
        return h, J

    def output(self, sigma, sigma_dot) -> np.ndarray:
        """Output rate J(sigma) sigma_dot: the CMG output torque h_dot (N.m), eq. 2.5b."""
        return self.jacobian(sigma) @ np.asarray(sigma_dot, dtype=float)

    def subset(self, keep) -> "RotorArray":
        """The array of the elements where ``keep`` (a boolean mask or index list) is true."""
        keep = np.asarray(keep)
        return RotorArray(self.a[:, keep], self.b[:, keep], self.w[keep],
                          None if self.axes is None else self.axes[:, keep], self.name)

    def with_magnitudes(self, w) -> "RotorArray":
        """The same geometry with other element magnitudes."""
        return RotorArray(self.a, self.b, w, self.axes, self.name)


def zero_momentum_angles(array: RotorArray, sigma, tol: float = 1e-12, max_iter: int = 50):
    """Gimbal angles near sigma with zero array momentum, or None if Newton does not get there.

    Newton steps with the pseudoinverse (eqs. 2.4-2.6): sigma <- sigma - J^T (J J^T)^-1 h(sigma), the
    smallest change of the angles that removes the momentum to first order, until |h| < tol x the mean
    wheel momentum; the angles are returned wrapped into [-pi, pi).  None after max_iter steps (a
    start whose path runs through a singular J).
    """
    s = np.array(sigma, dtype=float)
    h_ref = float(np.mean(array.w))
    for _ in range(max_iter + 1):
        h = array.momentum(s)
        if np.linalg.norm(h) < tol * h_ref:
            return (s + np.pi) % (2 * np.pi) - np.pi
        J = array.jacobian(s)
        try:
            s = s - J.T @ np.linalg.solve(J @ J.T, h)
        except np.linalg.LinAlgError:
            return None
    return None


def reference_momentum(array: RotorArray) -> float:
    """h_ref: the mean wheel momentum of the array, N.m.s (J / h_ref is the dimensionless Jacobian of
    the SDA, o-DSR and DSEA laws, m / h_ref^3 the scale-free manipulability m_rel)."""
    return float(sum(array.w.tolist())) / array.n


def gimbal_frame(phi: float, theta: float, sigma: float) -> np.ndarray:
    """Direction cosine matrix C_VG of eq. 2.1 (3-2-3 Euler angles phi, theta, sigma).

    Columns are (-tau_hat, h_hat, sigma_hat) of the gimbal frame in the body frame.
    """
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cs, ss = np.cos(sigma), np.sin(sigma)
    return np.array([
        [cf * ct * cs - sf * ss, -cf * ct * ss - sf * cs, cf * st],
        [sf * ct * cs + cf * ss, -sf * ct * ss + cf * cs, sf * st],
        [-st * cs, st * ss, ct],
    ])


def cmg_array(phi, theta, h_wheel) -> RotorArray:
    """A CMG array with gimbal i placed by the Euler angles (phi_i, theta_i) of eq. 2.1.

    Parameters
    ----------
    phi, theta : array_like, shape (n,)
        Placement angles, rad.
    h_wheel : float or array_like, shape (n,)
        Wheel momentum of each unit, N.m.s.
    """
    phi = np.atleast_1d(np.asarray(phi, dtype=float))
    theta = np.broadcast_to(np.asarray(theta, dtype=float), phi.shape)
    h = np.broadcast_to(np.asarray(h_wheel, dtype=float), phi.shape).copy()
    frames = [gimbal_frame(p, t, 0.0) for p, t in zip(phi, theta)]
    a = np.column_stack([c[:, 1] for c in frames])      # momentum axis at sigma = 0
    g = np.column_stack([c[:, 2] for c in frames])      # gimbal axis
    b = np.cross(g.T, a.T).T                             # torque axis at sigma = 0
    return RotorArray(a, b, h, g, name=f"{len(phi)}-CMG array")


#: |g| - 1, |a| - 1 and g . a beyond which a table's axes are refused (the axes are data typed in by
#: hand or computed from angles; 1e-9 passes any rounding of a unit vector and no real typing error)
AXIS_TOL = 1e-9


@dataclass(frozen=True)
class Unit:
    """One CMG of a geometry table: its gimbal axis g and its spin (momentum) axis a at sigma = 0.

    Both are unit vectors in the body frame, a normal to g; b = g x a is the torque axis at
    sigma = 0 (eq. 2.2) and the spin axis turns as hhat(sigma) = a cos sigma + b sin sigma (eq. 2.4).
    """

    gimbal_axis: tuple[float, float, float]
    spin_axis: tuple[float, float, float]


def _vector(v, what: str) -> tuple[float, float, float]:
    x = np.asarray(v, dtype=float)
    if x.shape != (3,) or not np.all(np.isfinite(x)):
        raise ValueError(f"{what} must be 3 finite numbers, got {v!r}")
    return tuple(x.tolist())


def checked_units(units, name: str = "table") -> tuple[Unit, ...]:
    """The units of a geometry table, checked: ValueError naming the first unit at fault (1-based).

    Each unit is a :class:`Unit` or a pair (gimbal axis, spin axis at sigma = 0).  The gimbal axis and
    the spin axis must be unit vectors, and normal to each other, within AXIS_TOL.  The array must have
    at least three units and not all gimbal axes parallel (or antiparallel): every torque axis of unit
    i lies in the plane normal to g_i, so with one common axis J has rank 2 or less at every sigma.
    """
    out = []
    for i, unit in enumerate(units, start=1):
        if isinstance(unit, Unit):
            g, a = unit.gimbal_axis, unit.spin_axis
        else:
            try:
                g, a = unit
            except (TypeError, ValueError):
                raise ValueError(f"{name}: unit {i} must be a Unit or a pair (gimbal axis, spin axis), "
                                 f"got {unit!r}") from None
        g = _vector(g, f"{name}: unit {i}: the gimbal axis")
        a = _vector(a, f"{name}: unit {i}: the spin axis")
        for what, v in (("gimbal axis", g), ("spin axis", a)):
            length = math.sqrt(sum(c * c for c in v))
            if abs(length - 1.0) > AXIS_TOL:
                raise ValueError(f"{name}: unit {i}: the {what} {v} has length {length:.12g}, not 1")
        dot = sum(p * q for p, q in zip(g, a))
        if abs(dot) > AXIS_TOL:
            raise ValueError(f"{name}: unit {i}: the spin axis {a} is not normal to the gimbal axis {g} "
                             f"(g . a = {dot:.6g}); the spin axis turns in the plane normal to the gimbal axis")
        out.append(Unit(g, a))
    if len(out) < 3:
        raise ValueError(f"{name}: {len(out)} units cannot make torque about three axes; an array needs at least 3")
    G = np.array([u.gimbal_axis for u in out])
    if np.max(np.linalg.norm(np.cross(G[0], G), axis=1)) <= AXIS_TOL:
        raise ValueError(f"{name}: all {len(out)} gimbal axes are parallel to {out[0].gimbal_axis}: every torque "
                         f"axis lies in the plane normal to it, so the array is singular at every sigma")
    return tuple(out)


def array_from_units(units, h_wheel=1.0, name: str = "array") -> RotorArray:
    """The RotorArray of a table of checked units with wheel momenta h_wheel (N.m.s, one or one per unit).

    a_i and g_i are the table's columns, b_i = g_i x a_i (eq. 2.2), as :func:`cmg_array` builds them.
    """
    n = len(units)
    w = np.asarray(h_wheel, dtype=float)
    if w.ndim > 1 or w.size not in (1, n):
        raise ValueError(f"h_wheel must be one value or one per unit ({n} for the {name}), got shape {w.shape}")
    h = np.broadcast_to(w, (n,)).copy()
    a = np.column_stack([np.array(u.spin_axis) for u in units])
    g = np.column_stack([np.array(u.gimbal_axis) for u in units])
    b = np.cross(g.T, a.T).T
    return RotorArray(a, b, h, g, name=name)


@dataclass(frozen=True)
class Geometry:
    """A named array geometry: a table of units (:class:`Unit`, gimbal axis and spin axis at
    sigma = 0 of each), the wheel momenta given when the array is built.

    A parametric family (the pyramids, the roofs) computes its table from a skew angle: ``layout`` maps
    the angle (deg) to the units and ``skew_deg`` is its default.  A fixed table (the box, a user's own)
    has ``parametric`` False; its ``skew_deg`` is the one value :meth:`array` accepts (0 for a table
    with no skew angle), so that every geometry takes the same (h_wheel, skew_deg) arguments.

    The registry GEOMETRIES is the one place an array is defined: the FMUs take their number of
    gimbals, vector sizes and defaults from it, the orchestrator the array a run's parameters
    describe.
    """

    key: str
    name: str                           #: what the array is called in documentation and messages
    layout: Callable[[float], tuple]    #: skew angle (deg) -> the units, one per gimbal
    skew_deg: float = PYRAMID_SKEW_DEG  #: default skew angle, deg (fixed tables: the only one)
    parametric: bool = True             #: the skew angle is a parameter of the family
    source: str = ""                    #: where the geometry comes from

    def __post_init__(self):
        object.__setattr__(self, "_n", len(self.units()))     # checks the default table once

    @property
    def n(self) -> int:
        """Number of gimbals."""
        return self._n

    def skew(self, skew_deg: float | None = None) -> float:
        """The skew angle (deg) a build uses: the default for None; a fixed table refuses any other."""
        if skew_deg is None:
            return self.skew_deg
        skew = float(skew_deg)
        if not math.isfinite(skew):
            raise ValueError(f"the {self.name} skew angle must be finite, got {skew_deg!r}")
        if not self.parametric and abs(skew - self.skew_deg) > 1e-9:
            raise ValueError(f"the {self.name} has no free skew angle: it is built at {self.skew_deg} deg only, "
                             f"got {skew_deg!r}")
        return skew

    def units(self, skew_deg: float | None = None) -> tuple[Unit, ...]:
        """The table at this skew angle (deg), checked (:func:`checked_units`); made once per angle (a
        sweep's run builds its array four times: the two FMUs, its summary and its row)."""
        skew = self.skew(skew_deg)
        return _units(self, skew, math.copysign(1.0, skew))

    def array(self, h_wheel=1.0, skew_deg: float | None = None) -> RotorArray:
        """The array with these wheel momenta (N.m.s, one or one per unit) and skew angle (deg)."""
        return array_from_units(self.units(skew_deg), h_wheel, self.name)


@functools.lru_cache(maxsize=1024)
def _units(geometry: Geometry, skew_deg: float, sign: float) -> tuple[Unit, ...]:
    """Geometry.units, kept (the units are frozen); ``sign``, of the angle, keeps -0.0 and 0.0 apart, which
    are one key but need not make the same table."""
    return checked_units(geometry.layout(skew_deg), geometry.name)


def _euler_units(phi_deg, skew_deg: float) -> tuple[Unit, ...]:
    """Units placed by eq. 2.1 at azimuths phi_i and elevation skew: a_i and g_i are the second and third
    columns of C_VG(phi_i, skew, 0), computed as :func:`cmg_array` computes them."""
    theta = np.deg2rad(np.broadcast_to(np.asarray(skew_deg, dtype=float), (len(phi_deg),)))
    frames = [gimbal_frame(p, t, 0.0) for p, t in zip(np.deg2rad(np.asarray(phi_deg, dtype=float)), theta)]
    return tuple(Unit(tuple(c[:, 2].tolist()), tuple(c[:, 1].tolist())) for c in frames)


def pyramid_layout(n: int) -> Callable[[float], tuple[Unit, ...]]:
    """The n-CMG pyramid: eq. 2.1 with phi_i = (i - 1) 360/n deg and theta_i = the skew angle (thesis
    Fig. 2 for n = 4).  The spin axes at sigma = 0 are horizontal and sum to zero."""
    phi = tuple(360.0 * i / n for i in range(n))
    return functools.partial(_euler_units, phi)


def _roof_pair_axes(pairs: int, skew_deg: float) -> list[np.ndarray]:
    """Gimbal axes of a roof of ``pairs`` pairs: in the y-z plane (normal to the ridge x), at angles
    theta_k = skew (2k/(pairs - 1) - 1) from +z towards +y, k = 0 .. pairs - 1."""
    out = []
    for k in range(pairs):
        t = math.radians(skew_deg * (2.0 * k / (pairs - 1) - 1.0))
        out.append(np.array([0.0, math.sin(t), math.cos(t)]))
    return out


#: spin-axis phases at sigma = 0 of the roofs' units, deg: a = cos(psi) x + sin(psi) (x cross g).
#: Two pairs: +-45 deg on the first pair, 180 +- 45 deg on the second, so the pair sums (+-sqrt 2 x)
#: cancel; three pairs: each pair's two units opposite (45 and 225 deg).  Both give h(0) = 0 with J(0)
#: of full rank for every skew that keeps the pairs apart (the project's choice: no source fixes it).
ROOF_PHASES_DEG = {2: (45.0, -45.0, 135.0, -135.0), 3: (45.0, 225.0) * 3}


def roof_layout(pairs: int) -> Callable[[float], tuple[Unit, ...]]:
    """A roof array of ``pairs`` pairs of units with parallel gimbal axes (docs/theory.md section 1).

    The ridge is body x; every gimbal axis is normal to it, pair k's at theta_k from +z
    (:func:`_roof_pair_axes`), so every unit can hold momentum along x.  Units 2k+1 and 2k+2 share
    pair k's axis; their spin axes at sigma = 0 are given by ROOF_PHASES_DEG.
    """
    phases = ROOF_PHASES_DEG[pairs]

    def layout(skew_deg: float) -> tuple[Unit, ...]:
        x = np.array([1.0, 0.0, 0.0])
        units = []
        for i, g in enumerate(np.repeat(_roof_pair_axes(pairs, skew_deg), 2, axis=0)):
            psi = math.radians(phases[i])
            a = math.cos(psi) * x + math.sin(psi) * np.cross(x, g)
            units.append(Unit(tuple(g.tolist()), tuple(a.tolist())))
        return tuple(units)

    return layout


def table_geometry(units, name: str = "user array", key: str = "user", source: str = "") -> Geometry:
    """A geometry from a user's own table: a list of units, each a :class:`Unit` or a pair (gimbal axis,
    spin axis at sigma = 0) of unit vectors in the body frame, normal to each other.

    ValueError naming the first unit at fault (:func:`checked_units`).  The table has no skew angle
    (``parametric`` False, skew_deg 0).
    """
    table = checked_units(units, name)
    return Geometry(key, name, lambda skew_deg: table, 0.0, parametric=False,
                    source=source or "a user's table")


#: the array geometries, by key
GEOMETRIES = {g.key: g for g in (
    Geometry("pyramid3", "3-CMG pyramid", pyramid_layout(3),
             source="eq. 2.1 with phi_i = (i-1) 120 deg; no redundancy; skew default carried over from n = 4"),
    Geometry("pyramid4", "4-CMG pyramid", pyramid_layout(4), source="thesis Fig. 2, eq. 2.1"),
    Geometry("pyramid5", "5-CMG pyramid", pyramid_layout(5),
             source="eq. 2.1 with phi_i = (i-1) 72 deg; skew default carried over from n = 4"),
    Geometry("pyramid6", "6-CMG pyramid", pyramid_layout(6),
             source="eq. 2.1 with phi_i = (i-1) 60 deg; skew default carried over from n = 4"),
    Geometry("box", "4-CMG box", pyramid_layout(4), 90.0, parametric=False,
             source="the 4-CMG pyramid at 90 deg: gimbal axes +-x, +-y (Wie's 90-deg special case); singular "
                    "(rank 1) at sigma = 0, so start it elsewhere, e.g. at (45, -45, 45, -45) deg: zero momentum, "
                    "m = sqrt(2) h^3"),
    Geometry("roof4", "2-pair roof", roof_layout(2), 45.0,
             source="project definition (docs/theory.md): pairs at +-skew from z in the y-z plane"),
    Geometry("roof6", "3-pair roof", roof_layout(3), 60.0,
             source="project definition (docs/theory.md): pairs at -skew, 0, +skew from z in the y-z plane"),
)}
#: the geometry of the CmgArray and SteeringLaw FMUs
DEFAULT_GEOMETRY = GEOMETRIES["pyramid4"]


def pyramid(h_wheel=1.0, skew_deg: float = PYRAMID_SKEW_DEG) -> RotorArray:
    """The standard 4-CMG pyramid: phi_i = (i-1) 90 deg, theta_i = skew (thesis Fig. 2)."""
    return GEOMETRIES["pyramid4"].array(h_wheel, skew_deg)


def planar_arm(lengths) -> RotorArray:
    """Planar n-link arm with absolute link angles (eqs. 2.7-2.11b): x = sum L_i (cos t_i, sin t_i)."""
    L = np.atleast_1d(np.asarray(lengths, dtype=float))
    n = L.size
    a = np.tile([[1.0], [0.0]], (1, n))
    b = np.tile([[0.0], [1.0]], (1, n))
    return RotorArray(a, b, L, None, name=f"planar {n}-link arm")
