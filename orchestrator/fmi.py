"""Loading FMUs with fmpy, with one process-wide set of FMI callbacks.

pythonfmu 0.7 FMUs do not keep to their own instance's logger: a message can
arrive through the logger callback of another instance, even one freed long
ago (seen here: a second instance crashing the process by logging through the
callback of an fmpy.simulate_fmu run that had returned, and messages of one
instance arriving in another's callback).  So every instance this project loads
shares one callback structure that lives as long as the process, and messages
are filed by the instance name the FMU passes along, not by which callback ran.
Instance names must therefore be unique among the instances alive at a time.
"""
from __future__ import annotations

import atexit
import functools
import itertools
import os
import shutil
import sys
from pathlib import Path

from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

from fmus.lifecycle import GUID_FILE

_logs: dict[str, list[tuple[int, str]]] = {}
_first_error: dict[str, int] = {}       # instance -> when (a process-wide message count) it first logged an error
_count = itertools.count()
_unzipped: dict[tuple, str] = {}

#: where cmgsim's build (orchestrator.build.stamp_identity) records the GUID the FMU's binary and
#: resources were built with
GUID_RECORD = f"resources/{GUID_FILE}"


def recorded_guid(path: Path | str) -> str | None:
    """The GUID cmgsim's build stored in the FMU (GUID_RECORD), if any."""
    import zipfile
    with zipfile.ZipFile(path) as z:
        return z.read(GUID_RECORD).decode().strip() if GUID_RECORD in z.namelist() else None


def _cmgsim_interface(path: Path | str):
    """The <Tool name="cmgsim"><Interface> element of an FMU's model description's VendorAnnotations
    (fmus.base.cmgsim_annotation), or None (an FMU of another tool, or without one)."""
    import zipfile
    from xml.etree import ElementTree

    from fmus.base import ANNOTATION_TOOL
    with zipfile.ZipFile(path) as z:
        root = ElementTree.fromstring(z.read("modelDescription.xml"))
    tool = next((t for t in root.iterfind("VendorAnnotations/Tool") if t.get("name") == ANNOTATION_TOOL), None)
    return None if tool is None else tool.find("Interface")


def recorded_geometry(path: Path | str) -> dict | None:
    """The array an FMU of cmgsim's was built for, from its model description's VendorAnnotations:
    {key, name, n, parametric, skew_deg, source, units}, units a tuple of (gimbal axis, spin axis) at
    the default skew angle; None for an FMU without one."""
    interface = _cmgsim_interface(path)
    g = None if interface is None else interface.find("Geometry")
    if g is None:
        return None
    units = tuple((tuple(float(x) for x in u.get("gimbal_axis").split()),
                   tuple(float(x) for x in u.get("spin_axis").split())) for u in g.iterfind("Unit"))
    return {"key": g.get("key"), "name": g.get("name"), "n": int(g.get("n")),
            "parametric": g.get("parametric") == "true", "skew_deg": float(g.get("skew_deg")),
            "source": g.get("source"), "units": units}


def recorded_optional_inputs(path: Path | str) -> set[str]:
    """The inputs (base names) an FMU of cmgsim's may leave unconnected at their start values, from its
    model description's VendorAnnotations; none for an FMU of another tool."""
    interface = _cmgsim_interface(path)
    return set() if interface is None else {e.get("name") for e in interface.iterfind("OptionalInput")}


_described: dict[tuple, tuple] = {}


def _file_key(path: Path | str) -> tuple:
    """A file's identity for the per-process caches below: the file (its device and inode, whatever path
    names it) and its version.  One stat: resolving the path as well cost a sweep's run 0.25 ms."""
    st = os.stat(path)
    return st.st_dev, st.st_ino, st.st_mtime_ns, st.st_ctime_ns, st.st_size


def described(path: Path | str) -> tuple:
    """(fmpy's model description, recorded_guid, recorded_optional_inputs, recorded_geometry) of an FMU
    file, read once per file (and version) per process: a sweep's runs wire the same FMUs thousands of
    times.  Raises what reading a broken file raises."""
    key = _file_key(path)
    if key not in _described:
        _described[key] = (read_model_description(str(path)), recorded_guid(path), recorded_optional_inputs(path),
                           recorded_geometry(path))
    return _described[key]


def unzipped(path: Path | str) -> str:
    """One extraction per FMU file (and version) per process, removed at exit.

    Loading the same binary path again reuses the loaded library instead of loading a
    fresh copy per instance, which keeps a long-running process (sweeps, soak) flat.
    """
    key = _file_key(path)
    if key not in _unzipped:
        _unzipped[key] = extract(str(path))
    return _unzipped[key]


@atexit.register
def _remove_unzipped():
    for d in _unzipped.values():
        shutil.rmtree(d, ignore_errors=True)


def shipped_kernels(fmu: Path | str):
    """The compiled kernels (fmus.kernels) the FMU of cmgsim's at ``fmu`` ships, loaded into this process
    once per version of the file, or those ``CMGSIM_KERNELS`` names (the slaves' own rule,
    fmus.kernels.library); None where the Python forms run: CMGSIM_KERNELS=python, not linux64, an FMU
    without them (another tool's, or built without a C compiler) or with kernels laid out otherwise.
    The monolithic reference's loops and result.csv's text (orchestrator.recorder) come from here."""
    from fmus import kernels
    if os.environ.get(kernels.SWITCH, "").strip():     # python, or a library
        return kernels.library()
    if not kernels.compiled_platform():
        return None
    st = Path(fmu).stat()
    return _kernels_in(str(fmu), st.st_size, st.st_mtime_ns)


@functools.cache
def _kernels_in(fmu: str, size: int, mtime: int):
    """The kernels library inside an FMU (resources/<package>/cmgsim_kernels_linux64.so), loaded once per
    version of the file (a library may be unlinked once loaded)."""
    import tempfile
    import zipfile

    from fmus import kernels
    with zipfile.ZipFile(fmu) as z:
        names = [n for n in z.namelist() if n.startswith("resources/") and n.endswith("/" + kernels.LIBRARY_NAME)]
        if not names:
            return None
        data = z.read(names[0])
    with tempfile.NamedTemporaryFile(prefix="cmgsim_kernels_", suffix=".so", delete=False) as f:
        f.write(data)
    try:
        return kernels.load(f.name)
    finally:
        os.unlink(f.name)


def _logger(component, instance_name, status, category, message):
    name = instance_name.decode("utf-8", "replace") if instance_name else ""
    text = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message)
    if name in _logs:
        _logs[name].append((int(status), text))
        if status >= 3:
            _first_error.setdefault(name, next(_count))


CALLBACKS = fmi2CallbackFunctions()
CALLBACKS.logger = fmi2CallbackLoggerTYPE(_logger)
CALLBACKS.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
CALLBACKS.freeMemory = fmi2CallbackFreeMemoryTYPE(free)


#: instances kept for reuse (keep), each reset by fmi2Reset, so in the state of a fresh instantiation:
#: {(the FMU file's _file_key, instance name, logging_on): FMU2Slave}
_kept: dict[tuple, object] = {}


def instantiate(path: Path | str, instance_name: str, md=None, logging_on: bool = True, reuse: bool = False):
    """An instantiated FMU2Slave and the list its log messages (status, text) are filed in.

    ``reuse``: an instance of this FMU file (and version) and name that :func:`keep` kept, if there is one,
    in place of a new one: it was reset (fmi2Reset), so it is in the state of a fresh instantiation, and
    the FMU's loading and fmi2Instantiate are saved (a sweep's worker runs thousands of runs)."""
    if reuse:
        fmu = _kept.pop((_file_key(path), instance_name, logging_on), None)
        if fmu is not None:
            log = _logs[instance_name] = []
            _first_error.pop(instance_name, None)
            return fmu, log
    path = str(path)
    md = md or read_model_description(path)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped(path),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName=instance_name)
    log = _logs[instance_name] = []
    _first_error.pop(instance_name, None)
    try:
        fmu.instantiate(False, CALLBACKS, logging_on)
    except Exception as exc:      # fmpy's plain Exception for a NULL instance: fail like any other FMI call
        from fmpy.fmi1 import FMICallException
        raise FMICallException("fmi2Instantiate", 4) from exc
    finally:
        # pythonfmu inserts the FMU's resources folder into sys.path at every instantiation: keep one
        # entry of each, so that a process running thousands of co-simulations stays as it started
        seen = set()
        sys.path[:] = [p for p in sys.path if not (p in seen or seen.add(p))]
    return fmu, log


def keep(path: Path | str, instance_name: str, fmu, logging_on: bool = True) -> bool:
    """Reset an instance the caller is done with (fmi2Reset) and keep it for the next
    ``instantiate(path, instance_name, reuse=True)``; False, and nothing kept, if one is kept for that
    file and name already or the reset fails: the caller then frees it.  A kept instance stays alive
    under its name until it is taken or the process exits (instance names are unique among the live
    instances: module docstring)."""
    key = (_file_key(path), instance_name, logging_on)
    if key in _kept:
        return False
    try:
        fmu.reset()
    except Exception:       # noqa: BLE001 -- fmpy's FMICallException, or a broken instance: not kept
        return False
    _kept[key] = fmu
    return True


def kept() -> dict:
    """{(file key, instance name, logging_on): FMU2Slave} of the instances kept now (a copy)."""
    return dict(_kept)


@atexit.register
def free_kept():
    """Free every kept instance (at exit, before the unzipped FMUs go)."""
    while _kept:
        _, fmu = _kept.popitem()
        try:
            fmu.freeInstance()
        except Exception:   # noqa: BLE001 -- freeing at exit: nothing to report it to
            pass


def messages(instance_name: str) -> list[tuple[int, str]]:
    """(status, text) of every message filed for the instance so far (also when instantiate failed)."""
    return _logs.get(instance_name, [])


def first_error(instance_name: str) -> int | None:
    """When the instance first logged an error (fmi2Error or worse), as a number that orders the
    first errors of all instances alive at a time; None if it has logged none."""
    return _first_error.get(instance_name)


def release(instance_name: str):
    """Stop filing messages for an instance (after freeInstance)."""
    _logs.pop(instance_name, None)
    _first_error.pop(instance_name, None)
