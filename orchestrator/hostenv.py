"""What a non-Python FMI host needs to load these FMUs, found from the running interpreter.

pythonfmu FMUs do not link libpython: a Python host (fmpy, ecospy in-process) has
it loaded already, but a C/C++ host such as Ecos's `ecos` program or fmuCheck
must preload it (LD_PRELOAD on Linux) and point the embedded interpreter at a
Python that has numpy and scipy (PYTHONHOME, PYTHONPATH).

Ecos (PyPI ecospy) needs libtbb.so.12, which PyPI's ``tbb`` wheel installs into the
environment's ``lib/`` folder (not on the loader's search path): :func:`import_ecospy`
loads it first, and the ``ecos`` program gets that folder through LD_LIBRARY_PATH.

The ``ecos`` program's result CSV names its columns ``instance::variable[TYPE]``, and a matrix
element's name holds an unquoted comma (``spacecraft::I[1,2][REAL]``), so a plain CSV reader splits
it in two: :func:`read_ecos_csv` reads it.
"""
from __future__ import annotations

import ctypes
import os
import shlex
import site
import stat
import sys
import sysconfig
from pathlib import Path


def libpython() -> Path:
    """The shared libpython of this interpreter; RuntimeError if it was built without one."""
    libdir, soname = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("INSTSONAME")
    candidates = [Path(libdir or "") / (soname or ""), Path(sys.base_prefix) / "lib" / (soname or "")]
    for c in candidates:
        if soname and c.is_file():
            return c
    raise RuntimeError(f"no shared libpython found for {sys.executable} (looked for {soname!r} in {libdir}); "
                       f"a non-Python FMI host needs a Python built with --enable-shared")


#: the TBB runtime ecospy's native library links, as PyPI's tbb wheel ships it
TBB_SONAME = "libtbb.so.12"


def environment_libdir() -> Path:
    """The ``lib/`` folder of this environment, where PyPI's tbb wheel puts its shared libraries."""
    return Path(sys.prefix) / "lib"


def host_environment() -> dict[str, str]:
    """Environment variables for a non-Python host running these FMUs with this Python."""
    paths = [p for p in site.getsitepackages() if Path(p).is_dir()]
    env = {"LD_PRELOAD": str(libpython()), "PYTHONHOME": sys.base_prefix, "PYTHONPATH": os.pathsep.join(paths)}
    libdir = environment_libdir()
    if (libdir / TBB_SONAME).is_file():       # for Ecos's `ecos` program
        env["LD_LIBRARY_PATH"] = os.pathsep.join([str(libdir)] + [p for p in os.environ.get(
            "LD_LIBRARY_PATH", "").split(os.pathsep) if p and p != str(libdir)])
    return env


def shell_exports() -> str:
    return "\n".join(f"export {k}={shlex.quote(v)}" for k, v in host_environment().items())


def import_ecospy():
    """ecospy, imported after loading PyPI tbb's libtbb.so.12 globally (its native library needs it).

    ImportError naming the missing package when neither ecospy nor a libtbb.so.12 can be had.
    """
    lib = environment_libdir() / TBB_SONAME
    if os.name == "posix" and lib.is_file():
        ctypes.CDLL(str(lib), mode=ctypes.RTLD_GLOBAL)
    try:
        import ecospy
    except OSError as exc:        # the native library did not load
        raise ImportError(f"ecospy could not load its native library ({exc}); `pip install tbb` into "
                          f"{sys.prefix} provides {TBB_SONAME}") from None
    return ecospy


def ecos_executable() -> Path:
    """The `ecos` program bundled with the ecospy wheel, made executable (pip drops its run bit)."""
    ecospy = import_ecospy()
    exe = Path(ecospy.__file__).parent / "binaries" / ("ecos.exe" if os.name == "nt" else "ecos")
    if not exe.is_file():
        raise RuntimeError(f"ecospy at {exe.parent} has no ecos program")
    for prog in (exe, exe.with_name("proxyfmu")):
        if prog.is_file() and not os.access(prog, os.X_OK):
            prog.chmod(prog.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    return exe


def ecos_csv_header(line: str) -> list[str]:
    """The column names of an Ecos result CSV's header line, as written: a name such as
    ``spacecraft::I[1,2][REAL]`` holds a comma of its own (its brackets are open at that comma)."""
    names, part = [], ""
    for token in line.strip().split(","):
        part = f"{part},{token}" if part else token
        if part.count("[") == part.count("]"):
            names.append(part.strip())
            part = ""
    if part:
        raise ValueError(f"an Ecos CSV header with unbalanced brackets at {part!r}")
    return names


def cmgsim_name(ecos_name: str) -> str:
    """``cmg::gimbal_angle[1][REAL]`` as cmgsim names it, ``cmg.gimbal_angle[1]`` (``time`` as it is)."""
    name = ecos_name.replace("::", ".", 1)
    if name.endswith("]") and "[" in name and name[name.rindex("[") + 1:-1].isupper():
        name = name[:name.rindex("[")]          # the type suffix: [REAL], [INTEGER], [BOOLEAN]
    return name


def read_ecos_csv(path) -> dict:
    """The result CSV of ``ecos simulate`` as {name: numpy column}, named as cmgsim names them
    (``time``, ``cmg.gimbal_angle[1]``, ``spacecraft.I[1,2]``, ...)."""
    import numpy as np
    with open(path, encoding="utf-8") as fh:
        header = ecos_csv_header(fh.readline())
        data = np.loadtxt(fh, delimiter=",", ndmin=2)
    if data.size and data.shape[1] != len(header):
        raise ValueError(f"{path}: {data.shape[1]} values per row, {len(header)} column names")
    return {cmgsim_name(n): data[:, k] if data.size else np.empty(0) for k, n in enumerate(header)}
