"""Build the project's FMUs (FMI 2.0 with pythonfmu, FMI 3.0 with pythonfmu3), then
validate them.

    python build_fmu.py                 # -> models/DamagedCompositePlate.fmu,
                                        #    models/AerodamageGustGenerator.fmu,
                                        #    models/fmi3/DamagedCompositePlate.fmu
    python build_fmu.py --out DIR       # somewhere else (the tests build into a temp dir)
    python build_fmu.py --only DamagedCompositePlate
    python build_fmu.py --only DamagedCompositePlate_fmi3   # the FMI 3.0 plate only

The FMI 3.0 plate (:func:`build_fmi3`, source ``fmu_src/DamagedCompositePlate_fmi3.py``) is
staged, made reproducible and validated like the FMI 2.0 FMUs below; its slave script is
its bundled model module itself (pythonfmu3 imports it once per process: no shim). Its
binary is pythonfmu3's C++ wrapper *patched* (:func:`patched_wrapper`: the patches
``fmu_src/pythonfmu3_patches/*.patch`` applied strictly to the installed pythonfmu3's
sources, compiled reproducibly with cmake, cached in ``build/pythonfmu3-wrapper/``), so that
fmi3ExitInitializationMode, fmi3Terminate and the setters can return fmi3Error; this needs
cmake, make, a C/C++ compiler and the Python headers (``--wrapper-cache DIR``: another
cache).

For each FMI 2.0 FMU this

1. stages the resources under names unique to the build (:func:`stage_entries`: a hash of
   the content as suffix): the model's module ``fmu_src/<FMU>.py`` as
   ``<FMU>_model_<hash>.py``, its adapter modules (:data:`SUPPORT`: ``fmu_common``,
   ``plate_core``, ``fmi_support``) as ``<module>_<hash>.py``, a clean copy of the ``aerodamage``
   package from ``src/`` as ``aerodamage_<hash>/`` (plate only: sources and data files, no
   caches), its presets ``src/aerodamage/case/presets/*.toml`` as ``resources/presets/``,
   ``resources/requirements.txt`` (numpy, scipy, threadpoolctl) for ``pythonfmu deploy``,
   and the slave script ``<FMU>_<hash>.py``, a shim (:func:`shim_script`) that imports the
   class, so that instantiating executes the model's module once per process;
2. runs pythonfmu's builder with ``canGetAndSetFMUstate`` and ``canSerializeFMUstate``;
3. rewrites the archive reproducibly: the GUID is derived from a SHA-256 hash of the
   content (every file, and modelDescription.xml with the GUID left out), the XML is
   re-serialised with a fixed layout, and the zip entries are sorted with fixed time stamps,
   so rebuilding unchanged sources gives the same GUID and a byte-identical FMU;
4. runs FMPy's ``validate_fmu`` and, when installed, ``fmutool -input X.fmu -check``
   (fmu-manipulation-toolbox), and exits with status 1 listing every problem found.

When both FMUs are built it also writes the co-simulation system "gust generator -> plate"
as an SSP archive, ``AerodamageGustPlate.ssp`` (SystemStructure.ssd + both FMUs), and copies
``models/OspSystemStructure.xml`` (the same system for libcosim/OSP, FMUs referenced by file
name) next to the FMUs when building elsewhere. The SSP's FMUs are start-value variants
(``build_one(..., start_values=..., variant="AerodamageGustPlate")``: the same models, their
own GUIDs, built and validated like the others) whose start values are the system's values,
so the SSP runs the same system under importers that apply the SSD's parameter bindings
(libcosim) and under those that ignore them (fmpy.ssp, Ecos); the bindings carry the same
values.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import re
import shutil
import subprocess
import sys
import tempfile
import uuid
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

ROOT = Path(__file__).resolve().parent
SRC = ROOT / "fmu_src"
LIB = ROOT / "src" / "aerodamage"
PRESETS = LIB / "case" / "presets"
MODELS = ROOT / "models"
FMUS = ("DamagedCompositePlate", "AerodamageGustGenerator")
#: the FMI 3.0 FMUs (pythonfmu3): FMU name (= model identifier) -> source script in fmu_src/;
#: built into ``<out>/fmi3/<name>.fmu`` (``--only DamagedCompositePlate_fmi3``)
FMUS3 = {"DamagedCompositePlate": "DamagedCompositePlate_fmi3"}
FMI3_DIR = "fmi3"
#: the pythonfmu3 version whose C++ wrapper the patches of :data:`WRAPPER_PATCHES` apply to:
#: another version fails the build (the patches are checked line by line, never fuzzily)
PATCHED_PYTHONFMU3 = "0.3.4"
#: the patches of pythonfmu3's C++ wrapper (unified diffs against ``pythonfmu-export/``,
#: ``patch -p1`` / ``git apply`` format), applied in name order; see their headers
WRAPPER_PATCHES = SRC / "pythonfmu3_patches"
#: where the compiled wrapper is cached, by the hash of its sources, compiler and Python
WRAPPER_CACHE = ROOT / "build" / "pythonfmu3-wrapper"
#: which staged resources each FMU needs besides its script and fmi_support.py
NEEDS_PHYSICS = {"DamagedCompositePlate": True, "AerodamageGustGenerator": False,
                 "DamagedCompositePlate_fmi3": True}
REQUIREMENTS = "numpy>=1.24\nscipy>=1.10\nthreadpoolctl>=3.5\n"
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)
_SKIP_DIRS = {"__pycache__", ".mypy_cache", ".pytest_cache", ".ruff_cache"}
_SKIP_SUFFIXES = {".pyc", ".pyo", ".so", ".orig", ".rej", ".swp"}


class BuildError(RuntimeError):
    """The build or the validation of an FMU failed."""


#: first line of every slave script: pythonfmu >= 0.6.4 re-executes the slave script into a
#: fresh namespace at each fmi2Instantiate and releases that namespace once too often (a crash
#: at the 2nd instantiation unless balanced) -- upstream pythonfmu issue #229. The extra
#: reference makes the release harmless, and stays harmless if upstream fixes it.
SHIM_FIRST_LINE = "import ctypes; ctypes.pythonapi.Py_IncRef(ctypes.py_object(globals()))"
_SUFFIX_LEN = 10


def _package_entries(src: Path) -> dict[str, bytes]:
    """The files of a Python package without caches, editor files or compiled objects:
    relative path (posix) -> content."""
    out: dict[str, bytes] = {}
    for path in sorted(src.rglob("*")):
        rel = path.relative_to(src)
        if any(part in _SKIP_DIRS or part.startswith(".") for part in rel.parts):
            continue
        if path.is_dir() or path.suffix in _SKIP_SUFFIXES or path.name.endswith("~"):
            continue
        out[rel.as_posix()] = path.read_bytes()
    return out


def _native_entries() -> dict[str, bytes]:
    """The compiled kernels (``aerodamage/kernels/_native/lib*.so``, built by ``pip install``
    from the C sources next to it) for the FMU's copy of the package, if they are present and
    built from those sources; else none, with a warning: the FMU then runs their numpy twins
    (the same results, slower). Relative path in the package (posix) -> content."""
    from aerodamage.kernels import _native

    lib = _native.library()
    if lib is None:
        print(f"build_fmu.py: warning: no compiled kernels ({_native.disabled_reason()}); "
              "the FMU will run their numpy twins (slower)", file=sys.stderr)
        return {}
    path = Path(lib._name)
    return {f"aerodamage/{path.relative_to(LIB).as_posix()}": path.read_bytes()}


def _copy_package(src: Path, dest: Path) -> None:
    """Copy a Python package without caches, editor files or compiled objects."""
    for rel, data in _package_entries(src).items():
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)


def bundle_suffix(entries: Mapping[str, bytes]) -> str:
    """The short content hash that makes the names of one build's bundled modules unique:
    the same sources give the same suffix (reproducible builds), other sources another."""
    h = hashlib.sha256()
    for rel in sorted(entries):
        data = entries[rel]
        h.update(rel.encode("utf-8") + b"\0" + len(data).to_bytes(8, "little") + data)
    return h.hexdigest()[:_SUFFIX_LEN]


def _rename_imports(text: str, renames: Mapping[str, str], where: str) -> str:
    """``text`` with its top-level imports of the modules ``renames`` (old -> new) renamed;
    BuildError if an import of one of them is left in another form."""
    for old, new in renames.items():
        text = re.sub(rf"^from {old}(?=[.\s])", f"from {new}", text, flags=re.M)
        if re.search(rf"^\s*(import\s+{old}\b|from\s+{old}\b)", text, flags=re.M):
            raise BuildError(f"{where}: imports {old} in a form the bundler cannot rename "
                             f"(use 'from {old}... import ...' at module level)")
    return text


#: the adapter modules of fmu_src/ that each FMU bundles besides its own script: the
#: FMI-version-neutral ones (fmu_common, and for the plate plate_core) and the support
#: module of its FMI version
SUPPORT = {"DamagedCompositePlate": ("fmu_common", "plate_core", "fmi_support"),
           "AerodamageGustGenerator": ("fmu_common", "fmi_support"),
           "DamagedCompositePlate_fmi3": ("fmu_common", "plate_core", "fmi3_support")}


def stage_entries(name: str, src: Path, presets: Path) -> tuple[str, dict[str, bytes]]:
    """The resources of FMU ``name`` with unique module names: (suffix, {path: content}).

    The model's class (``src/<name>.py``), the adapter modules it needs (:data:`SUPPORT`:
    ``fmu_common.py``, ``plate_core.py``, ``fmi_support.py`` or ``fmi3_support.py``) and
    (plate) the ``aerodamage`` package are bundled as ``<name>_model_<suffix>.py``,
    ``<module>_<suffix>.py`` and ``aerodamage_<suffix>/``, the suffix a hash of their
    content (:func:`bundle_suffix`), with the modules' imports of each other renamed to
    match (the package imports itself relatively). Python imports a module by name once per
    process, so FMUs built from other sources, or a host that imported its own
    ``aerodamage``, can never hand this FMU their copy.
    """
    model = src / f"{name}.py"
    support = SUPPORT[name]
    plain: dict[str, bytes] = {f"{name}.py": model.read_bytes(),
                               "requirements.txt": REQUIREMENTS.encode("utf-8")}
    plain.update({f"{m}.py": (src / f"{m}.py").read_bytes() for m in support})
    if NEEDS_PHYSICS[name]:
        plain.update({f"aerodamage/{k}": v for k, v in _package_entries(LIB).items()})
        plain.update(_native_entries())
        plain.update({f"presets/{p.name}": p.read_bytes()
                      for p in sorted(presets.glob("*.toml"))})
    suffix = bundle_suffix(plain)
    renames = {"aerodamage": f"aerodamage_{suffix}"}
    renames.update({m: f"{m}_{suffix}" for m in support})
    out: dict[str, bytes] = {}
    for rel, data in plain.items():
        top, _, rest = rel.partition("/")
        stem = rel.removesuffix(".py")
        if rel == f"{name}.py":
            text = _rename_imports(data.decode("utf-8"), renames, str(model))
            out[f"{name}_model_{suffix}.py"] = text.encode("utf-8")
        elif stem in support:
            text = _rename_imports(data.decode("utf-8"), renames, str(src / rel))
            out[f"{stem}_{suffix}.py"] = text.encode("utf-8")
        elif top == "aerodamage":  # relative imports and __package__ inside: renaming works
            out[f"aerodamage_{suffix}/{rest}"] = data
        else:
            out[rel] = data
    return suffix, out


def stage(name: str, src: Path, presets: Path, stage_dir: Path) -> tuple[str, list[Path]]:
    """Stage the project files of FMU ``name`` in ``stage_dir`` (:func:`stage_entries`);
    return the suffix of its module names and the top-level files and folders."""
    suffix, entries = stage_entries(name, src, presets)
    tops: dict[str, Path] = {}
    for rel, data in entries.items():
        target = stage_dir / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
        top = rel.split("/")[0]
        tops[top] = stage_dir / top
    return suffix, [tops[k] for k in sorted(tops)]


def shim_script(name: str, suffix: str, folder: Path, *, variant: str | None = None,
                start_values: Mapping[str, float | int] | None = None) -> Path:
    """Write the slave script of FMU ``name`` into ``folder``: ``<name>_<suffix>.py`` (a
    start-value variant: ``<name>_<variant>.py``, next to the plain one), the balancing line
    :data:`SHIM_FIRST_LINE`, then an import of the class from its bundled module
    ``<name>_model_<suffix>`` (a variant: the class made by
    ``fmi_support.start_value_variant``), executed once per process however often the FMU is
    instantiated.

    pythonfmu 0.7.0 imports the slave script as a module by its name (``slavemodule.txt``),
    executes the file again into a fresh namespace at every fmi2Instantiate, then takes the
    class *from the module imported first under that name*: the script's name is what
    decides whose code runs, hence the suffix. The script's namespace holds exactly one
    slave class (pythonfmu's loader takes the deepest Fmi2Slave subclass it finds there)."""
    folder.mkdir(parents=True, exist_ok=True)
    head = (f"{SHIM_FIRST_LINE}  # noqa: E702, I001  (first line: see build_fmu.py)\n"
            f"# The slave script of {name}, written by build_fmu.py: pythonfmu executes it at\n"
            f"# every fmi2Instantiate; the model lives in the bundled module\n"
            f"# {name}_model_{suffix} (imported once per process), so instantiating leaks\n"
            f"# nothing.\n"
)
    if variant is None:
        path = folder / f"{name}_{suffix}.py"
        path.write_text(head + f"from {name}_model_{suffix} import {name}\n", encoding="utf-8")
        return path
    for key, value in (start_values or {}).items():
        if not isinstance(value, int | float) or isinstance(value, bool):
            raise BuildError(f"{key}: a start value must be an int or a float, got {value!r}")
    module = f"{name}_{variant}"
    if not module.isidentifier():
        raise BuildError(f"variant: letters, digits and _ only, got {variant!r}")
    path = folder / f"{module}.py"
    path.write_text(
        head + f"# This variant: the same model with the start values of {variant}.\n"
        f"import fmi_support_{suffix} as _support\n"
        f"import {name}_model_{suffix} as _model\n\n"
        f"{name} = _support.start_value_variant(_model.{name}, {variant!r}, "
        f"{dict(start_values or {})!r})\n", encoding="utf-8")
    return path


def _guid(entries: dict[str, bytes], md_without_guid: bytes) -> str:
    h = hashlib.sha256()
    for arcname in sorted(entries):
        data = md_without_guid if arcname == "modelDescription.xml" else entries[arcname]
        h.update(arcname.encode("utf-8") + b"\0" + len(data).to_bytes(8, "little") + data)
    return "{" + str(uuid.UUID(bytes=h.digest()[:16], version=5)) + "}"


def _serialise(root: ET.Element) -> bytes:
    ET.indent(root, space="  ")
    return (b'<?xml version="1.0" encoding="UTF-8"?>\n'
            + ET.tostring(root, encoding="utf-8") + b"\n")


def make_reproducible(fmu: Path) -> str:
    """Rewrite ``fmu`` in place: content-hash GUID (FMI 3.0: instantiationToken), fixed XML
    layout, no generation time stamp, sorted zip; -> GUID."""
    with zipfile.ZipFile(fmu) as z:
        entries = {i.filename: z.read(i) for i in z.infolist() if not i.is_dir()}
    entries = {k: v for k, v in entries.items()
               if not (set(Path(k).parts) & _SKIP_DIRS) and Path(k).suffix != ".pyc"}
    root = ET.fromstring(entries["modelDescription.xml"])
    token = "instantiationToken" if root.get("fmiVersion", "").startswith("3") else "guid"
    root.set(token, "")
    root.attrib.pop("generationDateAndTime", None)
    guid = _guid(entries, _serialise(root))
    root.set(token, guid)
    entries["modelDescription.xml"] = _serialise(root)
    _write_zip(fmu, entries)
    return guid


def _write_zip(dest: Path, entries: dict[str, bytes]) -> None:
    """Write a reproducible archive: entries sorted, fixed time stamps and permissions,
    replaced atomically."""
    tmp = dest.with_name(dest.name + ".tmp")
    with zipfile.ZipFile(tmp, "w") as z:
        for arcname in sorted(entries):
            info = zipfile.ZipInfo(arcname, date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            info.create_system = 3
            z.writestr(info, entries[arcname])
    os.replace(tmp, dest)


def build_one(name: str, out_dir: Path, src: Path = SRC, presets: Path = PRESETS, *,
              start_values: Mapping[str, float | int] | None = None,
              variant: str | None = None) -> Path:
    """Build ``out_dir/<name>.fmu`` from ``src/<name>.py``; return its path.

    With ``start_values`` (and the ``variant`` tag naming them), build instead the variant
    ``out_dir/<name>-<variant>.fmu``: the same model (same model identifier, its own GUID)
    whose start values of the named variables are ``start_values`` -- in
    modelDescription.xml and in the running slave, so a host that sets nothing runs with
    them. A name that is not a variable fails the build; the built model description is
    checked against the values.
    """
    script = src / f"{name}.py"
    if not script.is_file():
        raise BuildError(f"{script}: no such slave script")
    if (start_values is None) != (variant is None):
        raise BuildError("start_values and variant go together")
    out_dir.mkdir(parents=True, exist_ok=True)
    dest = out_dir / (f"{name}.fmu" if variant is None else f"{name}-{variant}.fmu")
    with tempfile.TemporaryDirectory(prefix=f"stage_{name}_") as tmp:
        stage_dir = Path(tmp) / "resources"
        suffix, files = stage(name, src, presets, stage_dir)
        if variant is not None:
            files.append(shim_script(name, suffix, stage_dir))
        script = shim_script(name, suffix, Path(tmp) / "script", variant=variant,
                             start_values=start_values)
        built = _run_builder(script, dest, files, stage_dir)
    built = Path(built)
    if built != dest:
        shutil.move(built, dest)
    make_reproducible(dest)
    if start_values is not None:
        _check_start_values(dest, start_values)
    return dest


def build_fmi3(name: str, out_dir: Path, src: Path = SRC, presets: Path = PRESETS, *,
               wrapper_cache: Path = WRAPPER_CACHE) -> Path:
    """Build the FMI 3.0 FMU ``out_dir/fmi3/<name>.fmu`` from ``src/<FMUS3[name]>.py`` with
    pythonfmu3; return its path.

    The resources are staged as for FMI 2.0 (:func:`stage_entries`: hash-suffixed module
    names, the same ``aerodamage`` package, presets and ``plate_core``/``fmu_common``), with
    ``fmi3_support`` instead of ``fmi_support``. The slave script is the model's module
    itself (``<source>_model_<suffix>.py``): pythonfmu3 imports it once per process (it
    does not re-execute the script at each instantiation as pythonfmu 0.7.0 does, so no
    shim is needed) and finds the class by the line ``class <name>(Fmi3Slave):``. The
    archive is then made reproducible (:func:`make_reproducible`: the instantiationToken a
    hash of the content, no time stamp, sorted zip).

    The FMU carries pythonfmu3's C++ wrapper *patched* (:func:`patched_wrapper`, compiled
    from pythonfmu3's sources with the patches in ``fmu_src/pythonfmu3_patches/``, cached in
    ``wrapper_cache``; :func:`install_patched_wrapper`): with it, fmi3ExitInitializationMode
    and the other calls the slave refuses return fmi3Error. Without cmake, make, a C/C++
    compiler or the Python headers the build fails naming the missing tool -- it never falls
    back to the stock wrapper.
    """
    stem = FMUS3[name]
    if not (src / f"{stem}.py").is_file():
        raise BuildError(f"{src / stem}.py: no such slave script")
    library = patched_wrapper(wrapper_cache)  # first: a missing tool fails before anything
    dest_dir = out_dir / FMI3_DIR
    dest_dir.mkdir(parents=True, exist_ok=True)
    dest = dest_dir / f"{name}.fmu"
    with tempfile.TemporaryDirectory(prefix=f"stage_{stem}_") as tmp:
        stage_dir = Path(tmp) / "resources"
        suffix, files = stage(stem, src, presets, stage_dir)
        script = stage_dir / f"{stem}_model_{suffix}.py"
        files = [f for f in files if f != script]
        built = _run_builder(script, Path(tmp) / "built", files, stage_dir, suffix, fmi3=True)
        shutil.move(built, dest)
    install_patched_wrapper(dest, name, library)
    make_reproducible(dest)
    return dest


# ---------------------------------------------------------------------- pythonfmu3's wrapper
_WRAPPER_LIB = "libpythonfmu-export.so"
_HUNK = re.compile(r"^@@ -(\d+)(?:,(\d+))? \+(\d+)(?:,(\d+))? @@")


def parse_patch(patch: str, where: str) -> list[tuple[str, list[tuple[int, list[str],
                                                                      list[str]]]]]:
    """The files and hunks of the unified diff ``patch``: [(path after ``b/``, [(first old
    line, old lines, new lines), ...]), ...]; BuildError naming ``where`` if malformed."""
    files: list[tuple[str, list[tuple[int, list[str], list[str]]]]] = []
    lines = patch.splitlines(keepends=True)
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("--- "):
            new = lines[i + 1] if i + 1 < len(lines) else ""
            if not new.startswith("+++ b/"):
                raise BuildError(f"{where}: '+++ b/<path>' expected after line {i + 1}")
            files.append((new[len("+++ b/"):].split("\t")[0].strip(), []))
            i += 2
            continue
        m = _HUNK.match(line)
        i += 1
        if m is None:
            continue
        if not files:
            raise BuildError(f"{where}: a hunk before any '--- a/' header (line {i})")
        n_old = int(m.group(2) or 1)
        n_new = int(m.group(4) or 1)
        old: list[str] = []
        new_lines: list[str] = []
        while (len(old) < n_old or len(new_lines) < n_new) and i < len(lines):
            kind, body = lines[i][:1], lines[i][1:]
            i += 1
            if kind not in " -+":  # a '\\' line: "No newline at end of file"
                continue
            if kind in " -":
                old.append(body)
            if kind in " +":
                new_lines.append(body)
        if (len(old), len(new_lines)) != (n_old, n_new):
            raise BuildError(f"{where}: a hunk ends early (line {i})")
        files[-1][1].append((int(m.group(1)), old, new_lines))
    if not files or not all(hunks for _, hunks in files):
        raise BuildError(f"{where}: not a unified diff")
    return files


def apply_patch(files: Mapping[str, bytes], patch: str, where: str) -> dict[str, bytes]:
    """``files`` (relative path -> content) with the unified diff ``patch`` applied.

    Strict: every hunk's old lines (context and removed) must be found exactly, at the line
    the hunk names, in the file the diff names; anything else is a BuildError naming
    ``where`` -- a patch made for one pythonfmu3 version never lands elsewhere by fuzz."""
    out = dict(files)
    for target, hunks in parse_patch(patch, where):
        if target not in out:
            raise BuildError(f"{where}: {target}: no such file in pythonfmu3's wrapper")
        text = out[target].decode("utf-8").splitlines(keepends=True)
        offset = 0
        for old_start, old, new in hunks:
            at = old_start - 1 + offset
            if text[at:at + len(old)] != old:
                raise BuildError(f"{where}: the hunk at line {old_start} of {target} does not "
                                 f"match pythonfmu3's source (another pythonfmu3 version? the "
                                 f"patches are for {PATCHED_PYTHONFMU3})")
            text[at:at + len(old)] = new
            offset += len(new) - len(old)
        out[target] = "".join(text).encode("utf-8")
    return out


def wrapper_sources(patches: Path = WRAPPER_PATCHES) -> dict[str, bytes]:
    """The sources of pythonfmu3's C++ wrapper (the installed package's
    ``pythonfmu-export/``: relative path -> content) with the patches applied; BuildError if
    the installed pythonfmu3 is not :data:`PATCHED_PYTHONFMU3` or a patch does not apply."""
    import pythonfmu3

    version = getattr(pythonfmu3, "__version__", "?")
    if version != PATCHED_PYTHONFMU3:
        raise BuildError(f"pythonfmu3 {version} is installed; the wrapper patches in "
                         f"{patches} are for {PATCHED_PYTHONFMU3} (install it: pip install -c "
                         f"constraints.txt -e '.[fmu]', or port the patches)")
    export = Path(pythonfmu3.__file__).parent / "pythonfmu-export"
    files = {p.relative_to(export).as_posix(): p.read_bytes()
             for p in sorted(export.rglob("*")) if p.is_file()
             and not (set(p.relative_to(export).parts) & {"build", "__pycache__"})}
    found = sorted(patches.glob("*.patch"))
    if not found:
        raise BuildError(f"{patches}: no *.patch file")
    for patch in found:
        files = apply_patch(files, patch.read_text(encoding="utf-8"), str(patch))
    return files


def wrapper_tools() -> dict[str, str]:
    """The tools that compile the wrapper: cmake, make, a C and a C++ compiler (``CC``,
    ``CXX`` or gcc/g++), and the Python headers; BuildError naming each one missing."""
    import sysconfig

    found = {"cmake": shutil.which("cmake"), "make": shutil.which("make"),
             "C compiler": shutil.which(os.environ.get("CC", "")) if os.environ.get("CC")
             else shutil.which("gcc") or shutil.which("cc"),
             "C++ compiler": shutil.which(os.environ.get("CXX", "")) if os.environ.get("CXX")
             else shutil.which("g++") or shutil.which("c++")}
    missing = [k for k, v in found.items() if v is None]
    include = Path(sysconfig.get_paths()["include"])
    if not (include / "Python.h").is_file():
        missing.append(f"the Python headers ({include}/Python.h; Debian: python3-dev)")
    if missing:
        raise BuildError("the FMI 3.0 FMU carries a patched pythonfmu3 wrapper compiled from "
                         "source, and these tools are missing: " + ", ".join(missing)
                         + " (Debian: apt-get install cmake make g++)")
    return {k: str(v) for k, v in found.items()}


def _tool_version(exe: str) -> str:
    res = subprocess.run([exe, "--version"], capture_output=True, text=True, timeout=60,
                         check=False)
    return res.stdout.strip()


def wrapper_key(sources: Mapping[str, bytes], tools: Mapping[str, str]) -> str:
    """The cache key of the compiled wrapper: a SHA-256 of the patched sources, the
    versions of the compilers and cmake, and the Python version (its headers)."""
    h = hashlib.sha256(bundle_suffix(sources).encode("ascii"))
    for name in sorted(tools):
        h.update(f"{name}\0{_tool_version(tools[name])}\0".encode())
    h.update(f"python\0{sys.version}\0{sys.implementation.cache_tag}".encode())
    return h.hexdigest()


def patched_wrapper(cache: Path = WRAPPER_CACHE, patches: Path = WRAPPER_PATCHES) -> bytes:
    """The patched pythonfmu3 wrapper, ``libpythonfmu-export.so`` (x86_64 Linux), compiled
    with pythonfmu3's own CMakeLists.txt from :func:`wrapper_sources` -- or taken from
    ``cache/<key>/`` (:func:`wrapper_key`) when it was compiled before.

    Reproducible: the sources are compiled in a temporary folder whose path is mapped away
    (``-ffile-prefix-map``), in Release mode, the library stripped (``-s``), no RPATH; the
    sources use no ``__DATE__``/``__TIME__``. The same sources, compiler and Python give a
    byte-identical library, wherever the clone lives."""
    sources = wrapper_sources(patches)
    tools = wrapper_tools()
    key = wrapper_key(sources, tools)
    cached = cache / key[:24] / _WRAPPER_LIB
    if cached.is_file():
        return cached.read_bytes()
    with tempfile.TemporaryDirectory(prefix="pythonfmu3_wrapper_") as tmp:
        top = Path(tmp).resolve()
        export = top / "pythonfmu-export"
        for rel, data in sources.items():
            (export / rel).parent.mkdir(parents=True, exist_ok=True)
            (export / rel).write_bytes(data)
        flags = f"-ffile-prefix-map={top}=/pythonfmu3"
        configure = [tools["cmake"], "-S", str(export), "-B", str(export / "build"),
                     "-DCMAKE_BUILD_TYPE=Release", f"-DPython3_EXECUTABLE={sys.executable}",
                     f"-DCMAKE_C_COMPILER={tools['C compiler']}",
                     f"-DCMAKE_CXX_COMPILER={tools['C++ compiler']}",
                     f"-DCMAKE_MAKE_PROGRAM={tools['make']}",
                     f"-DCMAKE_CXX_FLAGS={flags}", f"-DCMAKE_C_FLAGS={flags}",
                     "-DCMAKE_SHARED_LINKER_FLAGS=-s", "-DCMAKE_SKIP_RPATH=ON",
                     "-G", "Unix Makefiles"]
        env = {**os.environ, "SOURCE_DATE_EPOCH": "0", "LC_ALL": "C"}
        for cmd in (configure, [tools["cmake"], "--build", str(export / "build")]):
            res = subprocess.run(cmd, capture_output=True, text=True, timeout=900,
                                 check=False, env=env, cwd=top)
            if res.returncode != 0:
                raise BuildError(f"compiling the patched pythonfmu3 wrapper failed "
                                 f"({' '.join(cmd[:2])}):\n{res.stdout[-3000:]}\n"
                                 f"{res.stderr[-3000:]}")
        lib = top / "resources" / "binaries" / "x86_64-linux" / _WRAPPER_LIB
        if not lib.is_file():
            raise BuildError(f"compiling the patched pythonfmu3 wrapper made no {_WRAPPER_LIB}")
        data = lib.read_bytes()
    cached.parent.mkdir(parents=True, exist_ok=True)
    part = cached.with_name(f"{_WRAPPER_LIB}.{os.getpid()}.tmp")
    part.write_bytes(data)
    os.replace(part, cached)
    return data


def install_patched_wrapper(fmu: Path, name: str, library: bytes,
                            patches: Path = WRAPPER_PATCHES) -> None:
    """Put the patched wrapper into the FMI 3.0 FMU ``fmu`` (model identifier ``name``):
    ``binaries/x86_64-linux/<name>.so`` is ``library`` (:func:`patched_wrapper`), the
    wrapper's sources in ``sources/`` get the same patches (they are what the binary was
    compiled from), and pythonfmu3's stock Windows binary is left out (it would behave
    differently: no status from initialisation). The modelDescription's ``generationTool``
    says so. The archive is then made reproducible by :func:`make_reproducible`."""
    with zipfile.ZipFile(fmu) as z:
        entries = {i.filename: z.read(i) for i in z.infolist() if not i.is_dir()}
    so = f"binaries/x86_64-linux/{name}.so"
    if so not in entries:
        raise BuildError(f"{fmu}: no {so} to replace")
    entries[so] = library
    for key in [k for k in entries if k.startswith("binaries/") and k != so]:
        del entries[key]
    sources = {k.removeprefix("sources/"): v for k, v in entries.items()
               if k.startswith("sources/")}
    for patch in sorted(patches.glob("*.patch")):
        sources = apply_patch(sources, patch.read_text(encoding="utf-8"), str(patch))
    entries.update({f"sources/{k}": v for k, v in sources.items()})
    root = ET.fromstring(entries["modelDescription.xml"])
    names = ", ".join(p.stem for p in sorted(patches.glob("*.patch")))
    root.set("generationTool", f"PythonFMU3 {PATCHED_PYTHONFMU3} with its C++ wrapper patched "
             f"({names}; aerodamage build_fmu.py)")
    entries["modelDescription.xml"] = _serialise(root)
    _write_zip(fmu, entries)


def _run_builder(script: Path, dest: Path, files: list[Path], stage_dir: Path,
                 suffix: str | None = None, fmi3: bool = False) -> Path:
    """Run pythonfmu's builder (``fmi3``: pythonfmu3's, which writes into the folder
    ``dest``) on ``script`` with the staged ``files``; the modules it imports from the
    (temporary) staging folder, or named with the build's ``suffix``, are forgotten
    afterwards, so that an FMU of the same build run later in this process imports its own
    copy."""
    if fmi3:
        from pythonfmu3 import FmuBuilder
    else:
        from pythonfmu import FmuBuilder

    before = set(sys.modules)
    added = [str(stage_dir), str(script.parent)]
    sys.path[:0] = added
    sys.modules.pop(script.stem, None)
    try:
        if fmi3:
            return Path(FmuBuilder.build_FMU(script, dest=dest, project_files=files,
                                             canGetAndSetFMUState=True,
                                             canSerializeFMUState=True))
        return Path(FmuBuilder.build_FMU(script, dest=dest, project_files=files,
                                         canGetAndSetFMUstate=True,
                                         canSerializeFMUstate=True))
    finally:
        for path in added:
            while path in sys.path:
                sys.path.remove(path)
        for mod in set(sys.modules) - before:
            file = getattr(sys.modules[mod], "__file__", None) or ""
            top = mod.partition(".")[0]
            if (mod == script.stem or file.startswith(str(stage_dir.parent))
                    or (suffix is not None and top.endswith(f"_{suffix}"))):
                del sys.modules[mod]


def _check_start_values(fmu: Path, start_values: Mapping[str, float | int]) -> None:
    """BuildError unless ``fmu``'s model description declares ``start_values``."""
    with zipfile.ZipFile(fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    declared = {sv.get("name"): typed.get("start") for sv in root.iter("ScalarVariable")
                for typed in sv}
    wrong = {k: declared.get(k) for k, v in start_values.items()
             if declared.get(k) is None or float(str(declared[k])) != float(v)}
    if wrong:
        raise BuildError(f"{fmu.name}: start values {wrong} declared instead of "
                         f"{dict(start_values)}")


def fmpy_problems(fmu: Path) -> list[str]:
    """Problems reported by ``fmpy.validation.validate_fmu``."""
    from fmpy.validation import validate_fmu

    return [str(p) for p in validate_fmu(str(fmu))]


def fmutool_problems(fmu: Path) -> list[str] | None:
    """Problems reported by ``fmutool -input X.fmu -check``; None if fmutool is missing."""
    exe = shutil.which("fmutool") or shutil.which("fmutool", path=str(Path(sys.executable).parent))
    if exe is None:
        return None
    res = subprocess.run([exe, "-input", str(fmu), "-check"], capture_output=True, text=True,
                         timeout=300, check=False)
    text = res.stdout + res.stderr
    problems = [line.strip() for line in text.splitlines()
                if line.lstrip().startswith(("ERROR", "WARNING", "CRITICAL"))]
    if res.returncode != 0:
        problems.append(f"fmutool exited with status {res.returncode}")
    if "No semantic error" not in text:
        problems.append("fmutool did not report 'No semantic error':\n" + text.strip())
    return problems


def validate(fmu: Path, *, use_fmutool: bool = True) -> list[str]:
    """Every problem FMPy (and fmutool) find in ``fmu``, prefixed with the checker's name."""
    problems = [f"fmpy: {p}" for p in fmpy_problems(fmu)]
    if use_fmutool:
        tool = fmutool_problems(fmu)
        if tool is None:
            print(f"{fmu.name}: fmutool not installed (pip install fmu-manipulation-toolbox); "
                  "skipped its check", file=sys.stderr)
        else:
            problems += [f"fmutool: {p}" for p in tool]
    return problems


#: the system "gust generator -> plate": (component, FMU, {parameter: value}), the same
#: values as models/OspSystemStructure.xml. The plate runs the paper's cantilever at
#: lambda_bar = 18 (its start values) with its built-in paper gust switched off; the gust
#: generator makes that gust instead, G_A = 0.004 sin(120 t) as a downwash angle, i.e.
#: w_g = 0.004 U sin(120 t) with U = 498.4886 m/s, the flow speed of the preset at
#: lambda_bar = 18 (``Case.flow_speed``; tests/test_fmu_build.py checks these numbers).
#:
#: The system gives the same numbers under every importer:
#:
#: * it does not rely on an importer applying its parameter bindings (fmpy.ssp and Ecos do
#:   not; libcosim does): its FMUs are start-value variants (:func:`build_one` with
#:   ``start_values``, file ``<FMU>-AerodamageGustPlate.fmu``, own GUID) whose own start
#:   values are these values, and the bindings carry the same values for importers that
#:   apply them;
#: * it does not depend on how an importer initialises the connections: the gust is 0 at
#:   t = 0 (a sine), so fmpy.ssp, which starts every connector at 0 instead of passing the
#:   generator's initial output, feeds the plate's first step the same input as libcosim
#:   and Ecos. Hence no Dryden turbulence here (``sigma_w = 0``): it starts in its
#:   stationary state, with a non-zero output at t = 0 (0.2 % in xi_max after 1 s between
#:   fmpy.ssp and libcosim at sigma_w = 0.5 m/s).
SYSTEM_NAME = "AerodamageGustPlate"
SYSTEM_STEP = 0.005
SYSTEM_STOP = 1.0
SYSTEM_COMPONENTS: tuple[tuple[str, str, dict[str, float | int]], ...] = (
    ("gust", "AerodamageGustGenerator", {
        "velocity_amplitude": 1.993954, "velocity_frequency": 19.09859317102744,
        "sigma_w": 0.0, "L_w": 533.4, "U": 498.4886, "seed": 1, "sample_time": 0.001}),
    ("plate", "DamagedCompositePlate", {"gust.amplitude": 0.0}),
)
SYSTEM_CONNECTIONS = (("gust", "gust_velocity", "plate", "gust_velocity"),
                      ("gust", "gust_pressure", "plate", "gust_pressure"))
#: plate outputs exposed as connectors of the system (recorded by fmpy.ssp)
SYSTEM_PLATE_OUTPUTS = ("tip_displacement", "midpoint_stress", "xi_max", "lambda_fl",
                        "flutter_margin")
_SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
_SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
_SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"


def system_description() -> bytes:
    """SystemStructure.ssd (SSP 1.0) of the system gust generator -> plate."""
    ET.register_namespace("ssd", _SSD)
    ET.register_namespace("ssc", _SSC)
    ET.register_namespace("ssv", _SSV)

    def q(ns: str, tag: str) -> str:
        return f"{{{ns}}}{tag}"

    root = ET.Element(q(_SSD, "SystemStructureDescription"),
                      {"version": "1.0", "name": SYSTEM_NAME})
    system = ET.SubElement(root, q(_SSD, "System"), {"name": SYSTEM_NAME})
    elements = ET.SubElement(system, q(_SSD, "Elements"))
    kinds = {"gust": [("gust_velocity", "output"), ("gust_pressure", "output")],
             "plate": [("gust_velocity", "input"), ("gust_pressure", "input")]
             + [(n, "output") for n in SYSTEM_PLATE_OUTPUTS]}
    for comp, fmu, params in SYSTEM_COMPONENTS:
        c = ET.SubElement(elements, q(_SSD, "Component"),
                          {"name": comp, "type": "application/x-fmu-sharedlibrary",
                           "source": f"resources/{system_fmu_name(fmu)}"})
        conns = ET.SubElement(c, q(_SSD, "Connectors"))
        for name, kind in kinds[comp]:
            con = ET.SubElement(conns, q(_SSD, "Connector"), {"name": name, "kind": kind})
            ET.SubElement(con, q(_SSC, "Real"))
        if params:
            bindings = ET.SubElement(c, q(_SSD, "ParameterBindings"))
            binding = ET.SubElement(bindings, q(_SSD, "ParameterBinding"))
            values = ET.SubElement(binding, q(_SSD, "ParameterValues"))
            pset = ET.SubElement(values, q(_SSV, "ParameterSet"),
                                 {"version": "1.0", "name": f"{comp}-parameters"})
            plist = ET.SubElement(pset, q(_SSV, "Parameters"))
            for name, value in params.items():
                par = ET.SubElement(plist, q(_SSV, "Parameter"), {"name": name})
                if isinstance(value, int):
                    ET.SubElement(par, q(_SSV, "Integer"), {"value": str(value)})
                else:
                    ET.SubElement(par, q(_SSV, "Real"), {"value": repr(float(value))})
    connections = ET.SubElement(system, q(_SSD, "Connections"))
    for a, ca, b, cb in SYSTEM_CONNECTIONS:
        ET.SubElement(connections, q(_SSD, "Connection"),
                      {"startElement": a, "startConnector": ca, "endElement": b,
                       "endConnector": cb})
    ET.SubElement(root, q(_SSD, "DefaultExperiment"),
                  {"startTime": "0.0", "stopTime": repr(SYSTEM_STOP)})
    return _serialise(root)


def system_fmu_name(fmu: str) -> str:
    """File name, inside the SSP, of the start-value variant of FMU ``fmu``."""
    return f"{fmu}-{SYSTEM_NAME}.fmu"


def build_system_fmus(out_dir: Path, src: Path = SRC, presets: Path = PRESETS) -> list[Path]:
    """Build the SSP's FMUs into ``out_dir``: each FMU of :data:`SYSTEM_COMPONENTS` with
    the system's values as its start values (:func:`build_one`); return their paths."""
    return [build_one(fmu, out_dir, src, presets, start_values=params, variant=SYSTEM_NAME)
            for _, fmu, params in SYSTEM_COMPONENTS]


def build_ssp(out_dir: Path, fmus: Sequence[Path]) -> Path:
    """Write ``out_dir/AerodamageGustPlate.ssp`` from the system's FMUs ``fmus``
    (:func:`build_system_fmus`, in the order of :data:`SYSTEM_COMPONENTS`)."""
    dest = out_dir / f"{SYSTEM_NAME}.ssp"
    entries = {"SystemStructure.ssd": system_description()}
    for (_, fmu, _), path in zip(SYSTEM_COMPONENTS, fmus, strict=True):
        entries[f"resources/{system_fmu_name(fmu)}"] = path.read_bytes()
    _write_zip(dest, entries)
    return dest


def main(argv: Sequence[str] | None = None) -> int:
    """Command line entry point; returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=MODELS, help="output folder (models/)")
    parser.add_argument("--src", type=Path, default=SRC,
                        help="folder with the slave scripts and fmi_support.py")
    parser.add_argument("--presets", type=Path, default=PRESETS,
                        help="folder of the *.toml presets to bundle "
                             "(src/aerodamage/case/presets/)")
    fmi3_choices = [FMUS3[n] for n in FMUS3]
    parser.add_argument("--only", choices=[*FMUS, *fmi3_choices], action="append",
                        help="build only this FMU (repeatable; DamagedCompositePlate_fmi3: "
                             "the FMI 3.0 plate, fmi3/DamagedCompositePlate.fmu)")
    parser.add_argument("--wrapper-cache", type=Path, default=WRAPPER_CACHE,
                        help="where the compiled pythonfmu3 wrapper of the FMI 3.0 FMU is "
                             "cached (build/pythonfmu3-wrapper/)")
    parser.add_argument("--no-fmutool", action="store_true",
                        help="skip the fmutool check even when it is installed")
    args = parser.parse_args(argv)
    out, src, presets = args.out.resolve(), args.src.resolve(), args.presets.resolve()
    names = args.only or [*FMUS, *fmi3_choices]
    built = [_build_and_validate(name, out, src, presets, not args.no_fmutool,
                                 wrapper_cache=args.wrapper_cache.resolve())
             for name in names]
    failed = None in built
    if not failed and set(FMUS) <= set(names):
        with tempfile.TemporaryDirectory(prefix="system_fmus_") as tmp:
            system = [_build_and_validate(fmu, Path(tmp), src, presets, not args.no_fmutool,
                                          start_values=params, variant=SYSTEM_NAME)
                      for _, fmu, params in SYSTEM_COMPONENTS]
            paths = [p for p in system if p is not None]
            if len(paths) == len(system):
                print(f"{build_ssp(out, paths)}: written")
            else:
                failed = True
        osp = MODELS / "OspSystemStructure.xml"
        if osp.is_file() and out != MODELS.resolve():
            shutil.copyfile(osp, out / osp.name)
    return 1 if failed else 0


def _build_and_validate(name: str, out: Path, src: Path, presets: Path, use_fmutool: bool,
                        wrapper_cache: Path = WRAPPER_CACHE, **variant: Any) -> Path | None:
    """Build and validate one FMU (:func:`build_one` with ``variant``), printing the
    outcome; its path, or None if the build failed or a validator found a problem."""
    try:
        fmi3 = {stem: fmu for fmu, stem in FMUS3.items()}.get(name)
        fmu = (build_fmi3(fmi3, out, src, presets, wrapper_cache=wrapper_cache)
               if fmi3 is not None
               else build_one(name, out, src, presets, **variant))
    except Exception as exc:  # report and go on with the next FMU
        print(f"{name}: build failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return None
    problems = validate(fmu, use_fmutool=use_fmutool)
    if problems:
        print(f"{fmu}: {len(problems)} problem(s):", file=sys.stderr)
        for p in problems:
            print(f"  - {p}", file=sys.stderr)
        return None
    with zipfile.ZipFile(fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
        guid = root.get("guid") or root.get("instantiationToken")
    where = fmu if not variant else f"{fmu.name} (for {SYSTEM_NAME}.ssp)"
    print(f"{where}: built and validated, guid {guid}")
    return fmu

if __name__ == "__main__":
    sys.exit(main())
