"""What a sweep's runs need, by content: the scenario's text and the FMUs' bytes, keyed by hash.

A run spec (:mod:`orchestrator.run_list`) names its scenario and the FMU of each instance by
:func:`digest` only, so that it means the same on any machine; where the files are is the business of
whoever runs it, through a map {digest: path on this machine} (:func:`orchestrator.outcome.run_one`):

* the local process pool's workers share the client's disk: the map points at the scenario file and
  at the sweep's FMU snapshot where they are (:attr:`Content.paths`);
* a worker of a Dask cluster may share no disk with the client: it is sent :meth:`Content.bundle`, the
  files' names and bytes, once (a task's result that every run depends on), and :func:`materialize` writes
  each file once per worker process into a temporary folder of its own, named by its digest.
"""
from __future__ import annotations

import atexit
import hashlib
import shutil
import tempfile
import threading
from dataclasses import dataclass, field
from pathlib import Path


def digest(*parts: bytes) -> str:
    """sha256 over the sha256 of each part (hex): the files' key, also in a sweep's sweep.json."""
    h = hashlib.sha256()
    for p in parts:
        h.update(hashlib.sha256(p).digest())
    return h.hexdigest()


@dataclass
class Content:
    """The files of a sweep's runs: the scenario and the FMU of every instance, each by digest."""

    scenario: str                                            #: digest of the scenario file
    fmus: dict[str, str]                                     #: instance -> digest of its .fmu
    #: for a sweep that varies the array (array.geometry): {key: instance -> digest} of each array's FMUs
    array_fmus: dict[str, dict[str, str]] = field(default_factory=dict)
    paths: dict[str, Path] = field(default_factory=dict)     #: digest -> the file on this machine
    data: dict[str, bytes] = field(default_factory=dict, repr=False)   #: digest -> its bytes, as hashed

    def bundle(self) -> dict[str, tuple[str, bytes]]:
        """{digest: (the file's path here, bytes)}: what a worker that sees none of these files is sent
        (the path only names the file, in a worker's copy and in messages: :func:`as_named_here`)."""
        return {h: (str(self.paths[h]), self.data[h]) for h in self.paths}


def sweep_content(scenario, fmu_dir, arrays=()) -> Content:
    """The Content of a scenario run with the FMUs of fmu_dir (a sweep's snapshot): its [fmus] entries
    resolved as a run resolves them (a model of fmu_dir, or an .fmu path relative to the scenario; the
    built-in models of the array for the scenario's [array] geometry, and for each key of ``arrays``,
    orchestrator.wiring.scenario_models), each file read once and hashed."""
    from .scenario import load_scenario
    from .wiring import fmu_path, scenario_models

    scen = load_scenario(scenario)
    content = Content("", {})

    def add(path: Path) -> str:
        data = path.read_bytes()
        h = digest(data)
        content.paths.setdefault(h, path.resolve())
        content.data.setdefault(h, data)
        return h

    content.scenario = add(Path(scenario))
    content.fmus = {inst: add(fmu_path(scen, model, Path(fmu_dir)))
                    for inst, model in scenario_models(scen).items()}
    for key in arrays:
        content.array_fmus[key] = {inst: add(fmu_path(scen, model, Path(fmu_dir)))
                                   for inst, model in scenario_models(scen, [("array.geometry", key)]).items()}
    return content


class CodeMismatch(RuntimeError):
    """A worker's cmgsim is not the client's (raised on the worker, turned into a SweepError by the sweep)."""


_code: list[str] = []


def code_digest() -> str:
    """Digest of the sources of the packages that compute a run and its row (orchestrator, cmgphysics;
    the FMUs are sent), by relative path and bytes: the same for a source tree and for a wheel built
    from it, so that a worker whose cmgsim differs from the client's can be refused."""
    if not _code:
        import cmgphysics
        parts = []
        for pkg in (Path(__file__).parent, Path(cmgphysics.__file__).parent):
            for f in sorted(pkg.rglob("*.py")):
                parts += [f.relative_to(pkg.parent).as_posix().encode(), f.read_bytes()]
        _code.append(digest(*parts))
    return _code[0]


def check_code(client_code: str):
    """Raise CodeMismatch, naming this machine and where its cmgsim is, if its code is not the client's."""
    if client_code != code_digest():
        import socket
        raise CodeMismatch(f"the cmgsim of the worker on {socket.gethostname()} ({Path(__file__).parent.parent}) "
                           f"is not the one that started the sweep")


_lock = threading.Lock()
_written: dict[str, Path] = {}        #: digest -> the file this process wrote (materialize)
_folder: list[Path] = []              #: this process's cache folder, once made


def materialize(bundle: dict[str, tuple[str, bytes]]) -> dict[str, Path]:
    """{digest: path} of a bundle's files, each written at its first call in this process (into
    <its temporary folder>/<digest>/<the file's name>, removed when the process exits) and reused after.

    A file whose bytes do not match its digest raises RuntimeError (the bundle was corrupted)."""
    with _lock:
        for h, (name, data) in bundle.items():
            if h in _written and _written[h].is_file():      # (a temp cleaner may have removed it)
                continue
            if digest(data) != h:
                raise RuntimeError(f"{name}: its bytes do not match the digest it was sent with ({h})")
            if not _folder:
                _folder.append(Path(tempfile.mkdtemp(prefix="cmgsim-content-")))
                atexit.register(shutil.rmtree, _folder[0], True)
            path = _folder[0] / h / Path(name).name
            path.parent.mkdir(exist_ok=True)
            tmp = path.with_name(path.name + ".part")
            tmp.write_bytes(data)
            tmp.replace(path)
            _written[h] = path
        return {h: _written[h] for h in bundle}


def as_named_here(message: str, bundle: dict[str, tuple[str, bytes]], files: dict[str, Path]) -> str:
    """A message of a run on a worker with the paths of its copies (files, from materialize) put back
    as the paths the client knows the files by, so that a failed row reads the same wherever it ran."""
    for h, path in files.items():
        message = message.replace(str(path), bundle[h][0])
    return message


def written() -> dict[str, str]:
    """{digest: path} of the files this process has materialized (what a worker holds)."""
    with _lock:
        return {h: str(p) for h, p in _written.items()}
