"""The slaves' compiled kernels: fmus/native/kernels.c, loaded with ctypes where the build put it.

The build compiles kernels.c with the machine's C compiler and ships it in each FMU beside this module
(orchestrator/build.py), so that loading an FMU compiles nothing.  A slave binds the kernels to its
own arrays when its parameters are applied (:func:`bind`): each context below holds pointers to the
slave's numpy arrays, which keep their memory for the slave's life (every write into them is in
place).  A kernel returns :data:`OK` when it wrote its results; otherwise the slave runs its Python
kernel, the readable source of the physics, which the compiled one follows operation for operation
(kernels.c's header): so a compiled and a Python step give the same numbers and the same errors.

The Python kernels run instead where no compiled form loads: on another platform than linux64, when
the build found no C compiler, or with ``CMGSIM_KERNELS=python`` in the environment (read when an
instance's parameters are applied), which is how tests/fmus/test_kernels.py compares the two forms.
``CMGSIM_KERNELS=/path/to/library.so`` loads that library instead (the source tree has none).
"""
from __future__ import annotations

import ctypes
import functools
import os
import platform
import sys
from pathlib import Path

import numpy as np

#: the compiled kernels' file, beside this module in an FMU's resources
LIBRARY_NAME = "cmgsim_kernels_linux64.so"
#: the environment variable that chooses the Python kernels ("python") although compiled ones load
SWITCH = "CMGSIM_KERNELS"
#: what a kernel returns once it has written its results (kernels.c; anything else: run the Python one)
OK = 0

_D = ctypes.POINTER(ctypes.c_double)
_B = ctypes.POINTER(ctypes.c_ubyte)


#: every context begins with the call's time and step (kernels.c)
_TIME = [("t", ctypes.c_double), ("dt", ctypes.c_double)]


class ArrayCtx(ctypes.Structure):
    _fields_ = [*_TIME, ("n", ctypes.c_long), ("rate_max", ctypes.c_double), ("bandwidth", ctypes.c_double),
                ("w", _D), ("a", _D), ("b", _D), ("rate_cmd", _D), ("failed", _B),
                ("angle", _D), ("rate", _D), ("h", _D), ("torque", _D)]


class SpacecraftCtx(ctypes.Structure):
    _fields_ = [*_TIME, ("inertia", _D), ("inertia_inv", _D), ("K", _D), ("k", ctypes.c_double),
                ("q_target", _D), ("omega0", _D),
                ("h_cmg", _D), ("torque_cmg", _D), ("torque_ext", _D), ("q_target_cmd", _D), ("omega_target", _D),
                ("max_substep", ctypes.c_double), ("H", _D), ("started", ctypes.c_long),
                ("q", _D), ("omega", _D), ("torque_cmd", _D), ("V", _D), ("att_error", _D), ("impulse", _D)]


#: the steering parameters the compiled laws read (cmgphysics.steering.SteeringParams)
LAW_PARAMETERS = ("rate_norm_max", "C", "p", "alpha0", "mu", "gsr_eps0", "gsr_omega", "gradient_gain", "ej_gain",
                  "sda_sv_min", "sda_eta", "dsea_sv_acp", "dsea_d0", "dsea_tau_min", "dsea_tau_max", "dsea_zeta",
                  "pred_null_rate", "pred_horizon", "pred_step", "pred_commit_step", "pred_commit_max", "pred_margin",
                  "pred_margin_rel")


class Law(ctypes.Structure):
    _fields_ = [("law", ctypes.c_long), *((name, ctypes.c_double) for name in LAW_PARAMETERS), ("gsr_phase", _D),
                ("odsr_weights", _D), ("gimbal_axes", _D)]


class SteerCtx(ctypes.Structure):
    _fields_ = [*_TIME, ("n", ctypes.c_long), ("w", _D), ("a", _D), ("b", _D), ("law", Law),
                ("torque_cmd", _D), ("angle", _D), ("failed", _B),
                ("rate_cmd", _D), ("m", _D), ("det_je", _D), ("torque_out", _D), ("memory", _D)]


class RefCtx(ctypes.Structure):
    _fields_ = [("n", ctypes.c_long), ("nsteps", ctypes.c_long), ("every", ctypes.c_long), ("dt", ctypes.c_double),
                ("w", _D), ("a", _D), ("b", _D), ("law", Law), ("torque", _D),
                ("inertia", _D), ("inertia_inv", _D), ("K", _D), ("k", ctypes.c_double), ("q_target", _D),
                ("y", _D), ("rows", ctypes.c_long),
                *((name, _D) for name in ("t", "sigma", "rate", "tau", "hdot", "h", "m", "det_je",
                                          "q", "omega", "V", "att_error"))]


class RayCtx(ctypes.Structure):
    _fields_ = [("n", ctypes.c_long), ("w", _D), ("G", _D), ("d", ctypes.c_double * 3),
                ("offset", ctypes.c_double * 3), ("nsphere", ctypes.c_long), ("sphere", _D),
                ("naxes", ctypes.c_long), ("axes", _D), ("npolar", ctypes.c_long), ("polar", _D),
                ("E", ctypes.c_double * 6), ("hull_d", ctypes.c_double * 3), ("hull_e", ctypes.c_double * 6),
                ("t", ctypes.c_double), ("u", ctypes.c_double * 3), ("face", ctypes.c_long)]


#: the laws kernels.c compiles, by their codes in cmgphysics.steering.LAWS (pseudoinverse, sr_inverse,
#: gsr_inverse, extended_jacobian, scaled_null_motion, local_gradient, sda, odsr, dsea, predictive: every law), which
#: kernels.c's LAW_ names repeat (a test holds the three to one another; the Spacecraft's FMU does not import
#: the steering laws to read them)
COMPILED_LAWS = frozenset({0, 1, 2, 3, 4, 5, 6, 7, 8, 9})
ODSR = 7

#: the kernels of each context: <slave>_outputs(ctx) and <slave>_step(ctx) (kernels.c)
_CONTEXTS = {"cmg_array": ArrayCtx, "spacecraft": SpacecraftCtx, "steer": SteerCtx}
#: the structures whose sizes the library reports (kernels.c's cmgsim_kernels_layout), in its order
_LAYOUT = (ArrayCtx, SpacecraftCtx, Law, SteerCtx, RefCtx, RayCtx)


def compiled_platform() -> bool:
    """The kernels are built for linux64 (x86_64 Linux), the FMUs' platform with a compiled front."""
    return sys.platform.startswith("linux") and platform.machine() in ("x86_64", "AMD64")


@functools.cache
def load(path: str):
    """The library at path with its kernels' signatures set, or None if it does not load or is laid out
    otherwise than this module declares."""
    try:
        lib = ctypes.CDLL(path)
    except OSError:
        return None
    # a library built from another kernels.c (an older FMU's, CMGSIM_KERNELS naming another) may lay its
    # contexts out otherwise: it is not used
    sizes = (ctypes.c_long * len(_LAYOUT))()
    try:
        lib.cmgsim_kernels_layout(sizes, ctypes.c_long(len(_LAYOUT)))
    except AttributeError:
        return None
    if list(sizes) != [ctypes.sizeof(c) for c in _LAYOUT]:
        return None
    # sum() of floats compensates its rounding from CPython 3.12 on (Neumaier), as py_sum then does
    lib.cmgsim_kernels_set_summation(ctypes.c_int(sys.version_info >= (3, 12)))
    for name in ("reference_open_loop", "reference_closed_loop", "envelope_ray"):
        getattr(lib, name).restype = ctypes.c_int
    for prefix in _CONTEXTS:
        for name in ("outputs", "step"):
            # no argtypes: the one argument is a ready c_void_p, which ctypes passes without converting
            getattr(lib, f"{prefix}_{name}").restype = ctypes.c_int
    return lib


def library():
    """The compiled kernels, or None where the Python kernels run (module docstring).  ``CMGSIM_KERNELS``
    = ``python`` chooses the Python kernels, a path to a library that one, and without it the kernels
    beside this module load."""
    choice = os.environ.get(SWITCH, "").strip()
    if choice.lower() == "python" or not compiled_platform():
        return None
    path = Path(choice) if choice else Path(__file__).resolve().parent / LIBRARY_NAME
    return load(str(path)) if path.is_file() else None


def pointer(arr: np.ndarray):
    """A C pointer to a slave's array (float64 or bool, contiguous: the slaves' own arrays are)."""
    if not arr.flags.c_contiguous:
        raise ValueError("the compiled kernels need contiguous arrays")
    return arr.ctypes.data_as(_B if arr.dtype == np.bool_ else _D)


def floats(x) -> np.ndarray:
    """x as a contiguous float64 array that a context may point to (the caller keeps it)."""
    return np.ascontiguousarray(np.asarray(x, dtype=float))


def bind(lib, ctx: ctypes.Structure, keep=()):
    """(step, outputs, io): the kernels of ctx's slave bound to it, ``step()`` and ``outputs()`` (each
    returns :data:`OK` when it wrote its results), and the context's time and step as a memoryview of two
    doubles, which the caller sets first (kernels.c; fmus.base.CmgSlave.bind_kernels).  ``keep``: the
    arrays made for the context, kept with it."""
    prefix = next(p for p, c in _CONTEXTS.items() if isinstance(ctx, c))
    ctx.keep = tuple(keep)
    address = ctypes.c_void_p(ctypes.addressof(ctx))
    io = memoryview(ctx).cast("B")[:2 * ctypes.sizeof(ctypes.c_double)].cast("d")
    return (functools.partial(getattr(lib, f"{prefix}_step"), address),
            functools.partial(getattr(lib, f"{prefix}_outputs"), address), io)


def array_fields(array) -> tuple[dict, list]:
    """The context fields of a cmgphysics.kinematics.RotorArray (n, w, a, b unit by unit) and the
    arrays made for them."""
    w, a, b = floats(array.w), floats(array.a.T), floats(array.b.T)
    return dict(n=array.n, w=pointer(w), a=pointer(a), b=pointer(b)), [w, a, b]


def law_struct(code: int, params, array) -> tuple[Law, list]:
    """The Law of a compiled law's code and its cmgphysics.steering.SteeringParams for a
    cmgphysics.kinematics.RotorArray, and the arrays made for it; ValueError where o-DSR's weights are not
    one per gimbal (as steering.odsr_inverse says)."""
    n = array.n
    phase = floats(params.gsr_phase)
    weights = floats(params.odsr_weights or (1.0,) * n) if code == ODSR else np.ones(n)
    if weights.size != n:
        raise ValueError(f"odsr_weights has {weights.size} values for {n} gimbals")
    axes = None if array.axes is None else floats(array.axes.T)      # the planar analog has none: DSEA declines
    return Law(law=code, gsr_phase=pointer(phase), odsr_weights=pointer(weights),
               gimbal_axes=None if axes is None else pointer(axes),
               **{name: float(getattr(params, name)) for name in LAW_PARAMETERS}), [phase, weights, axes]


def memory_size(n: int) -> int:
    """The doubles of one DSEA memory (cmgphysics.dsea.DseaMemory) of n gimbals as kernels.c holds it:
    its length (the gimbals it is for, 0: none), then theta and gs, n places each."""
    return 1 + 2 * n


def memory_buffer(n: int) -> np.ndarray:
    """SteerCtx.memory of n gimbals: the committed memory, then the one the last evaluation made (none)."""
    return np.zeros(2 * memory_size(n))


def read_memory(buffer: np.ndarray, slot: int) -> dict | None:
    """The memory in slot 0 (committed) or 1 (made by the last evaluation) of a :func:`memory_buffer`, as
    cmgphysics.steering.steer takes and gives it (None: none)."""
    n = (buffer.size // 2 - 1) // 2
    base = slot * memory_size(n)
    k = int(buffer[base])
    if k == 0:
        return None
    return {"theta": buffer[base + 1:base + 1 + k].tolist(), "gs": buffer[base + 1 + n:base + 1 + n + k].tolist()}


def write_memory(buffer: np.ndarray, slot: int, memory: dict | None):
    """Inverse of :func:`read_memory`; a memory of k < n gimbals (some failed) takes the first k places."""
    n = (buffer.size // 2 - 1) // 2
    base = slot * memory_size(n)
    buffer[base:base + memory_size(n)] = 0.0
    theta, gs = (memory["theta"], memory["gs"]) if memory else ((), ())
    k = len(theta)
    buffer[base] = k
    buffer[base + 1:base + 1 + k] = theta
    buffer[base + 1 + n:base + 1 + n + k] = gs


class ReferenceKernels:
    """The compiled loops of the monolithic reference (kernels.c's reference_open_loop and
    reference_closed_loop), for cmgphysics.simulate's ``compiled`` argument: each returns the records
    ({name: array}, cmgphysics.simulate.OPEN_LOOP_RECORDS or CLOSED_LOOP_RECORDS) or None where the
    kernels declined (the Python loop then runs)."""

    laws = COMPILED_LAWS

    def __init__(self, lib):
        self.lib = lib

    def _run(self, kernel, array, code, params, y, dt, nsteps, every, closed, k=0.0, **arrays):
        n, rows = array.n, nsteps // every + 2
        sizes = {"t": 1, "sigma": n, "sigma_dot": n, "torque_cmd": 3, "torque_out": 3, "h": 3, "m": 1, "det_je": 1,
                 **({"q": 4, "omega": 3, "V": 1, "att_error": 1} if closed else {})}
        out = {name: np.zeros((rows, size)) for name, size in sizes.items()}
        state = floats(y).copy()
        fields, keep = array_fields(array)
        law, keep_law = law_struct(code, params, array)
        given = {name: floats(v) for name, v in arrays.items()}
        field_of = {"sigma_dot": "rate", "torque_cmd": "tau", "torque_out": "hdot"}     # kernels.c's names
        ctx = RefCtx(nsteps=nsteps, every=every, dt=dt, law=law, k=float(k), y=pointer(state), **fields,
                     **{name: pointer(v) for name, v in given.items()},
                     **{field_of.get(name, name): pointer(v) for name, v in out.items()})
        status = getattr(self.lib, kernel)(ctypes.byref(ctx))
        del keep, keep_law        # what ctx pointed to lives until the kernel has returned
        if status != OK:
            return None
        return {name: v[:ctx.rows, 0] if v.shape[1] == 1 else v[:ctx.rows] for name, v in out.items()}

    def open_loop(self, array, code, params, sigma, dt, nsteps, every, taus):
        return self._run("reference_open_loop", array, code, params, sigma, dt, nsteps, every, False, torque=taus)

    def closed_loop(self, array, code, params, body, inertia_inv, y, dt, nsteps, every):
        return self._run("reference_closed_loop", array, code, params, y, dt, nsteps, every, True,
                         inertia=body.inertia, inertia_inv=inertia_inv, K=body.K, k=body.k, q_target=body.q_target)


class EnvelopeKernels:
    """kernels.c's envelope_ray, the search of cmgphysics.envelope for the envelope's distance along a
    ray, for cmgphysics.envelope.radial_extent's ``compiled`` argument (the orchestrator's scores)."""

    def __init__(self, lib):
        self.lib = lib

    def ray(self, d, offset, w, G, sphere, axes, polar):
        """(t, u, face) along the unit d, offset by ``offset``, of the units of momenta w about the axes G
        (rows), from the search's starts (as cmgphysics.envelope.radial_extent hands them over: each array
        float64 and contiguous), or None where the kernel declined (the Python search then runs)."""
        ctx = RayCtx(n=w.size, w=pointer(w), G=pointer(G), d=(ctypes.c_double * 3)(*d.tolist()),
                     offset=(ctypes.c_double * 3)(*offset.tolist()), nsphere=len(sphere), sphere=pointer(sphere),
                     naxes=len(axes), axes=pointer(axes), npolar=len(polar), polar=pointer(polar))
        if self.lib.envelope_ray(ctypes.byref(ctx)) != OK:
            return None
        return ctx.t, list(ctx.u), bool(ctx.face)
