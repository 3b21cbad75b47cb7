"""Build the three FMUs with pythonfmu, bundling the physics core and the shared base.

Each FMU's resources hold its slave (a distinct module name per FMU), the
``cmgphysics`` package and ``fmus/base.py``: the target needs only a Python with
numpy (scipy, imported by one function of cmgphysics.singularity, is not reached
by a slave).  ``documentation/index.html`` is generated from the slave's
docstring (equations, sign conventions) and its interface table; beside it go the FMU's reference
result, ``fmus/<folder>/reference/`` (input, options, expected output, the fmpy command: see
fmus/reference_results.py).

Private names.  An FMU's Python shares the host's interpreter (and sys.modules) in a
Python host and every other pythonfmu FMU's in any host, so the bundled copies go
under names of their own: ``cmgphysics_<tag>``, ``fmus_<tag>`` and ``<module>_<tag>``,
the tag a hash of everything bundled and of the FMU's name, with the absolute imports
of the copies rewritten to match (the sources keep theirs).  An FMU then runs the code
it carries, whatever the process imported before, and a host that imports
``cmgphysics`` after running an FMU gets its own.

The script pythonfmu is given is a one-line shim, ``<module>.py``, that imports the
slave from ``<module>_<tag>.py`` (the copy of ``fmus/<folder>/<module>.py``).  pythonfmu 0.7
compiles and runs the script's text again at every fmi2Instantiate, to find the
slave class, and never releases what that run defines (it keeps a list of each
class's MRO): with the slave itself in the script, every instance leaked a whole
class, its methods and its interface table, about 17 kB.  An import statement run
again defines nothing new.

Identity.  The same sources build the same bytes, so that an FMU a user imported elsewhere stays the
one a rebuild makes until something it carries changes (:func:`stamp_identity`): the GUID is a hash
of everything in the FMU, modelDescription.xml with its GUID left blank (pythonfmu would draw a new
uuid1 at every build); the model description has no generationDateAndTime (optional in FMI 2.0; a
build's clock is not a property of its content); and the zip holds its entries in name order, each
with the zip format's earliest time and the same permissions, stored as pythonfmu stores them.
pythonfmu's binaries and its own modules come as they are from the installed pythonfmu, the same
bytes at every build; the linux64 front (below) is compiled from its own folder, so that no path
of the checkout can get into it: the same compiler gives the same bytes.

The binary.  On Linux, ``binaries/linux64/<model>.so`` is not pythonfmu's binary but a front of
cmgsim's own, ``fmus/native/fmi2_front.c``, compiled at build time with the machine's C compiler
(``$CC``, else ``cc``) against the FMI 2.0 headers fmpy ships.  It loads pythonfmu's binary, put
beside it unchanged as ``libpythonfmu-export.so``, forwards every call, and makes two things visible
to a host that pythonfmu 0.7 hides: a call during which the slave logged an error returns
fmi2Error, and messages at error level reach the host's logger without loggingOn (README, pythonfmu
section).  The win64 binary stays pythonfmu's.

The kernels.  ``fmus/native/kernels.c``, the compiled forms of the slaves' per-step kernels, is
compiled at build time too (``-ffp-contract=off``) and shipped as ``cmgsim_kernels_linux64.so`` beside
the bundled ``fmus/kernels.py``, which loads it when an instance's parameters are applied; loading an
FMU compiles nothing.  Where it cannot load (another platform, a build without a C compiler, which
warns and still succeeds) the slaves run their Python kernels, with the same results.
"""
from __future__ import annotations

import contextlib
import hashlib
import html
import importlib
import os
import re
import shlex
import subprocess
import sys
import tempfile
import uuid
import warnings
from dataclasses import dataclass
from pathlib import Path

from .errors import UserError

ROOT = Path(__file__).resolve().parent.parent


#: the script given to pythonfmu (see the module docstring)
SHIM = '''"""pythonfmu entry point of {model}: the slave is in {module}.py (orchestrator/build.py)."""
import ctypes

from {module} import {model}  # noqa: F401

# pythonfmu 0.7 runs this text again at every fmi2Instantiate, with a locals dict of its own, and
# afterwards releases a reference to this module's namespace that it never took (Py_DECREF of
# PyModule_GetDict's borrowed dict).  A script that defines functions leaks enough references to hide
# that; one that only imports does not, and the namespace would be freed under the module.  So each
# such run takes the reference pythonfmu will release.  (Keeping the namespace in a list instead
# leaves the count short: freeing that list at interpreter exit freed the namespace twice.)
if locals() is not globals():
    ctypes.pythonapi.Py_IncRef(ctypes.py_object(globals()))
'''


@dataclass(frozen=True)
class FmuSpec:
    """Where an FMU's slave lives; FMUS is the single list of the project's FMUs, and a slave of the CMG
    array (one with a GEOMETRY) has a variant per geometry of cmgphysics.kinematics.GEOMETRIES
    (:meth:`for_geometry`), named by fmus.base.model_name."""

    folder: str       #: folder under fmus/
    module: str       #: script module name (distinct per FMU)
    model: str        #: class name = modelIdentifier = FMU file stem
    instance: str     #: default instance name in scenarios
    geometry: str | None = None     #: the geometry's key of a variant (None: the slave's own, FMUS)

    @property
    def script(self) -> Path:
        return ROOT / "fmus" / self.folder / f"{self.module}.py"

    @property
    def source(self) -> str:
        """The slave's path under ROOT, as bundle_sources() names it."""
        return f"fmus/{self.folder}/{self.module}.py"

    def slave_class(self):
        return getattr(importlib.import_module(f"fmus.{self.folder}.{self.module}"), self.model)

    @property
    def shim(self) -> str:
        """The name of the script pythonfmu is given (module docstring): the module's, with the geometry's
        key for a variant (pythonfmu imports it by name, and a build of several keeps each apart)."""
        return self.module if self.geometry is None else f"{self.module}_{self.geometry}"

    @property
    def per_geometry(self) -> bool:
        """The slave models the CMG array: it is built for each geometry."""
        return self.slave_class().GEOMETRY is not None

    def for_geometry(self, key: str) -> "FmuSpec":
        """The spec of this slave built for geometry ``key`` (the default geometry: this spec)."""
        from cmgphysics.kinematics import GEOMETRIES
        from fmus.base import model_name
        base = FmuSpec(self.folder, self.module, self.model, self.instance)
        if self.geometry is not None or not self.per_geometry:
            raise ValueError(f"{self.model} is not a slave that is built per geometry")
        name = model_name(self.model, GEOMETRIES[key])
        return base if name == self.model else FmuSpec(self.folder, self.module, name, self.instance, key)


FMUS = (
    FmuSpec("cmg_array", "cmg_array_fmu", "CmgArray", "cmg"),
    FmuSpec("steering", "steering_fmu", "SteeringLaw", "steering"),
    FmuSpec("spacecraft", "spacecraft_fmu", "Spacecraft", "spacecraft"),
)


def array_specs(key: str) -> list[FmuSpec]:
    """The specs of the FMUs of the array of geometry ``key``: its CmgArray and SteeringLaw (UserError
    naming the choices for a key that is not in cmgphysics.kinematics.GEOMETRIES)."""
    from cmgphysics.kinematics import GEOMETRIES
    if key not in GEOMETRIES:
        raise UserError(f"no array {key!r}; choose one of {', '.join(GEOMETRIES)} (cmgphysics.kinematics.GEOMETRIES)")
    return [spec.for_geometry(key) for spec in FMUS if spec.per_geometry]


def spec_of(model: str) -> FmuSpec | None:
    """The spec of a built-in model by name (CmgArray, CmgArray_roof6, Spacecraft); None if it is none."""
    from fmus.base import split_model_name
    for spec in FMUS:
        if spec.model == model:
            return spec
    base, geometry = split_model_name(model)
    for spec in FMUS:
        if spec.model == base and geometry is not None and spec.per_geometry:
            return spec.for_geometry(geometry.key)
    return None


#: the FMUs' linux64 binary, in front of pythonfmu's (module docstring), and the name it loads that one by
FRONT_SOURCE = ROOT / "fmus" / "native" / "fmi2_front.c"
PYTHONFMU_BINARY = "libpythonfmu-export.so"

#: the packages every FMU carries (None: every module), under private names (module docstring)
BUNDLED = {"cmgphysics": None, "fmus": ("__init__.py", "base.py", "kernels.py", "lifecycle.py")}
_IMPORT = re.compile(r"^(\s*(?:from|import)\s+)(" + "|".join(BUNDLED) + r")\b", re.M)


def bundle_sources() -> dict[str, str]:
    """{path under ROOT: text} of the code the FMUs carry: the BUNDLED modules and the slaves."""
    files = {}
    for package, only in BUNDLED.items():
        for f in sorted((ROOT / package).glob("*.py")):
            if only is None or f.name in only:
                files[f"{package}/{f.name}"] = f.read_text(encoding="utf-8")
    for spec in FMUS:
        files[spec.source] = spec.script.read_text(encoding="utf-8")
    return files


def bundle_tag(files: dict[str, str]) -> str:
    """The hash that names a bundle's private copies: equal bundles, equal names (the build adds the
    model's name, so that each FMU has copies of its own)."""
    digest = hashlib.sha256()
    for name in sorted(files):
        digest.update(f"{name}\0{files[name]}\0".encode())
    return digest.hexdigest()[:12]


def privatized(text: str, tag: str) -> str:
    """A bundled module's text with its absolute imports of the BUNDLED packages under the private names."""
    return _IMPORT.sub(lambda m: f"{m.group(1)}{m.group(2)}_{tag}", text)


def documentation_html(spec: FmuSpec) -> str:
    """index.html of an FMU, for a tool user who has only the .fmu: its docstring, its own tables (the
    steering laws), its variables, what a host gets for each call sequence and its reference result."""
    from fmus.base import interface_table
    from fmus.lifecycle import host_guide_html
    cls = spec.slave_class()
    tables = "".join(
        f"<h2>{html.escape(title)}</h2><p>{html.escape(text)}</p>\n<table><tr>"
        + "".join(f"<th>{html.escape(c)}</th>" for c in columns) + "</tr>\n"
        + "\n".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>" for row in rows)
        + "</table>\n" for title, text, columns, rows in cls.documentation_tables())
    tunable = [v.name for v in cls.INTERFACE if v.tunable]
    tuning = (f"<p>Tunable (a host may change them between steps; they apply at once): {', '.join(tunable)}.  The "
              f"other parameters are fixed when initialization ends.</p>" if tunable else
              "<p>Every parameter is fixed when initialization ends.</p>")
    reference = ("" if not reference_files(spec) else
                 '<h2>Reference result</h2><p><a href="README.txt">README.txt</a>, beside this page, gives the fmpy '
                 f"command that reproduces {spec.model}_ref.csv from {spec.model}_in.csv, and how to compare.</p>\n")
    module = importlib.import_module(f"fmus.{spec.folder}.{spec.module}")
    rows = "\n".join(
        "<tr>" + "".join(f"<td>{html.escape(str(r[k]))}</td>" for k in
                         ("name", "causality", "type", "unit", "start", "range", "description")) + "</tr>"
        for r in interface_table(cls.INTERFACE))
    return f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>{spec.model}</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto}} pre{{background:#f4f4f4;padding:1em}}
table{{border-collapse:collapse}} td,th{{border:1px solid #ccc;padding:.2em .5em;font-size:90%}}</style></head>
<body><h1>{spec.model}</h1><p>{html.escape(cls.description)}</p>
{geometry_html(cls.GEOMETRY)}<h2>Equations and conventions</h2><pre>{html.escape(module.__doc__ or '')}</pre>
{tables}<h2>Variables</h2><p>Vectors use FMI structured names, 1-based: <code>x[1]</code>, <code>I[2,3]</code>.</p>
<p>Ranges in interval notation: a round bracket excludes its bound (the modelDescription's min and max cannot).</p>
<table><tr><th>name</th><th>causality</th><th>type</th><th>unit</th><th>start</th><th>range</th><th>description</th></tr>
{rows}</table>
{tuning}<h2>What a host gets</h2><p>The FMU keeps the FMI 2.0 co-simulation state machine; a refusal changes
nothing.  This holds for the linux64 binary; under the win64 binary (pythonfmu's own) the same calls
and values are refused, but only fmi2DoStep's fmi2Discard shows it, and the message needs loggingOn.</p>
{host_guide_html()}{reference}<p>Built by cmgsim with pythonfmu. Source equations: B. S. Budiman, Singularity avoidance algorithms for
spacecraft attitude control using single gimbal control moment gyroscopes, Texas A&amp;M, 1991.</p>
</body></html>
"""


def geometry_html(geometry) -> str:
    """The section of index.html that says which array the FMU is built for ("" for an FMU without one):
    its definition and its table of units, as the model description's VendorAnnotations carry them."""
    if geometry is None:
        return ""
    from fmus.base import geometry_text
    skew = (f"The table below is at the default skew angle, {geometry.skew_deg:g} deg; the skew_angle parameter "
            f"turns it." if geometry.parametric else
            "The table is fixed: there is no skew angle, and no skew_angle parameter.")
    rows = "\n".join(f"<tr><td>{i}</td><td>{' '.join(f'{x:.6f}' for x in u.gimbal_axis)}</td>"
                     f"<td>{' '.join(f'{x:.6f}' for x in u.spin_axis)}</td></tr>"
                     for i, u in enumerate(geometry.units(), start=1))
    return f"""<h2>The array</h2><p>{html.escape(geometry_text(geometry))}.  {html.escape(skew)}  Vectors of
{geometry.n} elements (one per gimbal) have this order.  The model description carries the same in
VendorAnnotations (Tool "cmgsim", element Interface/Geometry).</p>
<table><tr><th>unit</th><th>gimbal axis g (body frame)</th><th>spin axis a at sigma = 0</th></tr>
{rows}</table>
"""


def reference_files(spec: FmuSpec) -> list[Path]:
    """The FMU's reference result (fmus/reference_results.py): input, options, expected output and the
    fmpy command, from ``fmus/<folder>/reference/``, shipped in its documentation folder (a geometry's
    variant has none: the reference is the default geometry's)."""
    if spec.geometry is not None:
        return []
    return sorted(p for p in (ROOT / "fmus" / spec.folder / "reference").glob("*") if p.is_file())


@contextlib.contextmanager
def _build_imports():
    """pythonfmu imports each shim, and through it the private copies, to find the slave class, and
    leaves the shim's folder in sys.path: afterwards neither those modules nor the folders stay in
    this process (an FMU instantiated here later must import its own copies).  Yields the set to
    which the build adds the top-level names it creates."""
    path, created = list(sys.path), set()
    try:
        yield created
    finally:
        sys.path[:] = path
        for name in [m for m in sys.modules if m.split(".")[0] in created]:
            del sys.modules[name]


def build_fmus(out_dir: Path | str = "build/fmus", models=None) -> dict[str, Path]:
    """Build the FMUs of FMUS (or those of ``models``, by name: any of FMUS, or a geometry's variant such
    as CmgArray_roof6, spec_of) into out_dir; returns {model name: path}.  Each is built aside and moved
    into place whole."""
    from pythonfmu.builder import FmuBuilder

    from fmus.kernels import LIBRARY_NAME
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise UserError(f"{out_dir} is a file, not a folder for the FMUs")
    out_dir.mkdir(parents=True, exist_ok=True)
    built = {}
    files = bundle_sources()
    with tempfile.TemporaryDirectory(prefix="cmgsim_build_") as tmp, _build_imports() as created:
        front = compile_front(Path(tmp) / "fmi2_front.so")
        compiled = compile_kernels(Path(tmp) / "kernels.so")
        for spec in _specs(models):
            # names of this FMU's own: each imports everything from its own resources folder, which
            # a host may remove (fmpy.simulate_fmu does) while another FMU of the build still runs
            tag = bundle_tag({**files, "model": spec.model})
            folder = Path(tmp) / spec.shim        # the shim's folder, where pythonfmu imports from
            for name, text in files.items():
                package, _, module = name.partition("/")
                if "/" not in module:              # a module of a BUNDLED package (the slaves below)
                    (folder / f"{package}_{tag}").mkdir(parents=True, exist_ok=True)
                    (folder / f"{package}_{tag}" / module).write_text(privatized(text, tag), encoding="utf-8")
            project = [folder / f"{package}_{tag}" for package in BUNDLED]
            if compiled is not None:           # beside fmus/kernels.py, which loads it
                (folder / f"fmus_{tag}" / LIBRARY_NAME).write_bytes(compiled.read_bytes())
            model = folder / f"{spec.module}_{tag}.py"
            model.write_text(privatized(files[spec.source], tag), encoding="utf-8")
            created.update([model.stem, spec.shim, *(p.name for p in project)])
            shim = folder / f"{spec.shim}.py"
            shim.write_text(SHIM.format(model=spec.model, module=model.stem), encoding="utf-8")
            doc = Path(tmp) / f"doc_{spec.model}"
            doc.mkdir()
            (doc / "index.html").write_text(documentation_html(spec), encoding="utf-8")
            for f in reference_files(spec):          # the reference result, beside index.html
                (doc / f.name).write_bytes(f.read_bytes())
            aside = Path(tmp) / f"{spec.model}.fmu"
            FmuBuilder.build_FMU(shim, dest=aside, project_files=project + [model], documentation_folder=doc,
                                 canGetAndSetFMUstate=True, canSerializeFMUstate=True)
            if front is not None:
                install_front(aside, spec.model, front)
            stamp_identity(aside)
            path = out_dir / f"{spec.model}.fmu"
            os.replace(aside, path)
            built[spec.model] = path
    return built


def _specs(models) -> list[FmuSpec]:
    """The specs of FMUS, or of the models named (UserError for a name that is no built-in model)."""
    if models is None:
        return list(FMUS)
    specs = []
    for model in models:
        spec = spec_of(model)
        if spec is None:
            raise UserError(f"no built-in model {model!r}: the models are {', '.join(s.model for s in FMUS)} and "
                            f"the arrays' CmgArray_<key>, SteeringLaw_<key> (cmgsim build --array KEY)")
        specs.append(spec)
    return specs


#: what the FMUs lose without the front, and without the compiled kernels
KEPT = ("these FMUs keep pythonfmu's binary, which reports no refusal before fmi2DoStep, logs nothing without "
        "loggingOn and may abort a plain C or fmpy host at exit")
KERNELS_KEPT = "these FMUs run the Python kernels only (the same results, several times slower per step)"
#: the compiled kernels' source (fmus/kernels.py loads them); FMUs of a build without them still work
KERNELS_SOURCE = ROOT / "fmus" / "native" / "kernels.c"


def compile_front(out: Path) -> Path | None:
    """fmus/native/fmi2_front.c compiled into out (module docstring); None, with a warning, when not
    building on Linux or when no C compiler is found: the FMUs then keep pythonfmu's binary."""
    import fmpy
    headers = Path(fmpy.__file__).parent / "c-code"          # fmi2Functions.h and the types it includes
    return _compile(FRONT_SOURCE, out, [f"-I{headers}", "-pthread"], ["-ldl"], "status front", KEPT)


def compile_kernels(out: Path) -> Path | None:
    """fmus/native/kernels.c compiled into out, for fmus/kernels.py to load; None, with a warning, when
    not building on linux64 or when no C compiler is found.  -ffp-contract=off: no fused multiply-add,
    so that the compiled kernels repeat the Python kernels' roundings (kernels.c's header)."""
    from fmus.kernels import compiled_platform
    if not compiled_platform():
        warnings.warn(f"the FMUs' compiled kernels ({KERNELS_SOURCE.name}) are built on linux64 only: "
                      f"{KERNELS_KEPT}", stacklevel=2)
        return None
    return _compile(KERNELS_SOURCE, out, ["-ffp-contract=off", "-fno-fast-math"], ["-lm"], "compiled kernels",
                    KERNELS_KEPT)


def _compile(source: Path, out: Path, flags: list, libraries: list, what: str, kept: str) -> Path | None:
    """A C source of fmus/native compiled into the shared library out with $CC (else cc); None, with a
    warning saying what the FMUs lose (kept), when not on Linux or when there is no C compiler; UserError
    when the compiler fails."""
    if not sys.platform.startswith("linux"):
        warnings.warn(f"the FMUs' {what} ({source.name}) is built on Linux only: {kept}", stacklevel=3)
        return None
    cc = shlex.split(os.environ.get("CC") or "cc")
    cmd = [*cc, "-std=c99", "-O2", "-shared", "-fPIC", *flags, source.name, "-o", str(out), *libraries]
    try:     # from the source's own folder: no path of the checkout in the binary (module docstring)
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=source.parent)
    except FileNotFoundError:
        warnings.warn(f"no C compiler ({cc[0]} was not found; install gcc, or name one in CC) for the FMUs' "
                      f"{what} ({source.name}): {kept}", stacklevel=3)
        return None
    if r.returncode != 0:
        raise UserError(f"compiling {source.name} failed ({' '.join(cmd)}): {r.stderr.strip()}")
    return out


def install_front(fmu: Path, model: str, front: Path):
    """Make the compiled front the FMU's linux64 binary, pythonfmu's beside it as PYTHONFMU_BINARY
    (stamp_identity then orders and stamps the entries)."""
    import zipfile
    binary = f"binaries/linux64/{model}.so"
    with zipfile.ZipFile(fmu) as z:
        entries = {i.filename: z.read(i) for i in z.infolist() if not i.is_dir()}
    entries[f"binaries/linux64/{PYTHONFMU_BINARY}"] = entries[binary]
    entries[binary] = front.read_bytes()
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_STORED) as z:
        for name, data in entries.items():
            z.writestr(name, data)


#: the namespace of the FMUs' name-based (version 5) GUIDs
GUID_NAMESPACE = uuid.uuid5(uuid.NAMESPACE_URL, "cmgsim:fmu")
#: every zip entry's time: the zip format's earliest (module docstring)
ZIP_TIME = (1980, 1, 1, 0, 0, 0)
_GUID_ATTRIBUTE = re.compile(r'\bguid="[^"]*"')


def content_guid(entries: dict[str, bytes]) -> str:
    """The GUID of an FMU with these files {name in the zip: bytes}: a hash of all of them, the GUID
    attribute of modelDescription.xml blank and the GUID record (orchestrator.fmi.GUID_RECORD) left out."""
    from .fmi import GUID_RECORD
    digest = hashlib.sha256()
    for name in sorted(set(entries) - {GUID_RECORD}):
        data = entries[name]
        if name == "modelDescription.xml":
            data = _GUID_ATTRIBUTE.sub('guid=""', data.decode("utf-8"), count=1).encode("utf-8")
        digest.update(f"{name}\0{len(data)}\0".encode())
        digest.update(data)
    return str(uuid.uuid5(GUID_NAMESPACE, digest.hexdigest()))


def stamp_identity(fmu: Path) -> str:
    """Rewrite a built FMU with its content's GUID (content_guid) in modelDescription.xml and in the GUID
    record a host checks it against (orchestrator.fmi.recorded_guid), its entries in name order with
    one time and one set of permissions (module docstring); returns the GUID."""
    import zipfile

    from .fmi import GUID_RECORD
    with zipfile.ZipFile(fmu) as z:
        entries = {i.filename: z.read(i) for i in z.infolist() if not i.is_dir()}
    guid = content_guid(entries)
    md = entries["modelDescription.xml"].decode("utf-8")
    entries["modelDescription.xml"] = _GUID_ATTRIBUTE.sub(f'guid="{guid}"', md, count=1).encode("utf-8")
    entries[GUID_RECORD] = guid.encode("ascii")
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_STORED) as z:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, ZIP_TIME)
            info.create_system, info.external_attr = 3, 0o100644 << 16      # Unix, a plain rw-r--r-- file
            z.writestr(info, entries[name])
    return guid


def missing_and_stale(fmu_dir: Path, models=None) -> tuple[list[str], list[str]]:
    """The models (those of FMUS, or those named) whose FMU is not in fmu_dir, and those whose FMU there
    is older than the sources."""
    fmu_dir = Path(fmu_dir)
    sources = list((ROOT / "cmgphysics").glob("*.py")) + list((ROOT / "fmus").rglob("*.py")) + \
        [FRONT_SOURCE, KERNELS_SOURCE, ROOT / "orchestrator" / "build.py"] + \
        [f for s in FMUS for f in reference_files(s)]          # the recipe: what goes into the FMUs
    newest = max(p.stat().st_mtime for p in sources)
    paths = {s.model: fmu_dir / f"{s.model}.fmu" for s in _specs(models)}
    missing = [m for m, p in paths.items() if not p.is_file()]
    return missing, [m for m, p in paths.items() if m not in missing and p.stat().st_mtime < newest]


def ensure_fmus(fmu_dir: Path, models=None) -> Path:
    """Build the FMUs (those of FMUS, and the models named, such as CmgArray_roof6) into fmu_dir if any is
    missing or older than the sources."""
    wanted = list(dict.fromkeys([s.model for s in FMUS] + list(models or ())))
    if any(missing_and_stale(fmu_dir, wanted)):
        build_fmus(fmu_dir, wanted)
    return Path(fmu_dir)
