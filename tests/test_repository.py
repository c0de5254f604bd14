"""Rules of the repository that a test can enforce (docs/ARCHITECTURE.md, README "Tests").

* Layers import only downwards: checks <- kernels <- case <- model <- analysis <- frontends
  (``aerodamage/__main__.py`` on top of the front ends); the FMU adapter in ``fmu_src/`` sits
  above all and nothing in the package imports it. Inside ``src/aerodamage`` imports of the
  package are relative (the FMU build bundles the package under another name).
* No ``_private`` name of one module is used by another (``from m import _x`` or ``m._x``)
  in the package or the FMU adapter.
* Nothing in the repository refers to notes outside it (the evidence is docs/verification.md).
* ``.ci/run`` runs exactly the README's test command.

Imports are read with :mod:`ast`, so lazy imports inside functions count too.
"""

from __future__ import annotations

import ast
import re
import resource
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "src" / "aerodamage"
FMU_SRC = ROOT / "fmu_src"
#: rank of each layer; a module may import from its own rank or below
LAYERS = {"checks": 0, "kernels": 1, "case": 2, "model": 3, "analysis": 4, "frontends": 5,
          "__main__": 6}
#: modules of the FMU adapter (fmu_src/), which the package must never import
ADAPTER_MODULES = {p.stem for p in FMU_SRC.glob("*.py")}


@dataclass(frozen=True)
class Import:
    """One imported name: ``module`` (dotted, absolute) and ``name`` (None for ``import m``)."""

    source: Path
    line: int
    module: str
    name: str | None


def package_modules() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py"))


def module_name(path: Path) -> str:
    """Dotted name of a file of the package: src/aerodamage/kernels/plate.py -> aerodamage...."""
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def layer(module: str) -> int | None:
    """Rank of a dotted ``aerodamage...`` name; None for the package's own ``__init__``."""
    parts = module.split(".")
    if len(parts) == 1:
        return None
    return LAYERS[parts[1]]


def imports(path: Path, package: str | None) -> Iterator[Import]:
    """Every import of ``path``, relative ones resolved against ``package`` (its package)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield Import(path, node.lineno, alias.name, None)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                assert package is not None, f"{path}:{node.lineno}: relative import"
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            for alias in node.names:
                yield Import(path, node.lineno, module, alias.name)


def _package_of(path: Path) -> str:
    name = module_name(path)
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


def _is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _where(imp: Import) -> str:
    return f"{imp.source.relative_to(ROOT)}:{imp.line}"


def test_the_layer_table_covers_every_subpackage() -> None:
    top = {p.stem if p.is_file() else p.name for p in PACKAGE.iterdir()
           if (p.is_dir() and (p / "__init__.py").is_file()) or p.suffix == ".py"}
    assert top - {"__init__"} == set(LAYERS), "add the new layer to LAYERS and ARCHITECTURE.md"


def test_layers_import_only_downwards() -> None:
    bad = []
    for path in package_modules():
        own = layer(module_name(path))
        for imp in imports(path, _package_of(path)):
            if imp.module.split(".")[0] in ADAPTER_MODULES | {"pythonfmu"}:
                bad.append(f"{_where(imp)}: the package imports the FMU adapter {imp.module}")
            if imp.module != "aerodamage" and not imp.module.startswith("aerodamage."):
                continue
            target = imp.module
            if imp.name is not None and target == "aerodamage":
                target = f"aerodamage.{imp.name}"  # from .. import kernels
            rank = layer(target)
            if own is None or (rank is not None and rank > own):
                bad.append(f"{_where(imp)}: {module_name(path)} imports {target}")
    assert not bad, "imports against the layer order:\n" + "\n".join(bad)


def test_no_absolute_imports_of_the_package_inside_it() -> None:
    bad = []
    for path in package_modules():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module or ""]
            else:
                continue
            bad += [f"{path.relative_to(ROOT)}:{node.lineno}: {n}" for n in names
                    if n == "aerodamage" or n.startswith("aerodamage.")]
    assert not bad, "use relative imports inside src/aerodamage:\n" + "\n".join(bad)


def _private_uses(path: Path, package: str | None) -> Iterator[str]:
    """``from <aerodamage module> import _x`` and ``<imported aerodamage module>._x``."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    modules: set[str] = set()  # local names bound to modules of the package
    for imp in imports(path, package):
        if not (imp.module == "aerodamage" or imp.module.startswith("aerodamage.")):
            continue
        if imp.name is not None and _is_private(imp.name):
            yield f"{_where(imp)}: imports {imp.name} from {imp.module}"
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith(
                "aerodamage")):
            modules.update(a.asname or a.name for a in node.names)
        elif isinstance(node, ast.Import):
            modules.update(a.asname or a.name.split(".")[0] for a in node.names
                           if a.name.startswith("aerodamage"))
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                and node.value.id in modules and _is_private(node.attr)):
            yield f"{path.relative_to(ROOT)}:{node.lineno}: uses {node.value.id}.{node.attr}"


def test_no_private_name_is_used_across_modules() -> None:
    bad = [msg for path in package_modules() for msg in _private_uses(path, _package_of(path))]
    bad += [msg for path in sorted(FMU_SRC.glob("*.py")) for msg in _private_uses(path, None)]
    assert not bad, "private names used across modules:\n" + "\n".join(bad)


def _cap_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (1024**3, 1024**3))  # 1 GiB for git ls-files


def tracked_files() -> list[Path]:
    """Files of the repository: tracked or new (not ignored), as git sees them."""
    try:
        out = subprocess.run(
            ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
            cwd=ROOT, capture_output=True, check=True, timeout=60,
            preexec_fn=_cap_memory).stdout
    except (OSError, subprocess.SubprocessError):
        pytest.skip("not a git checkout")
    return [ROOT / p for p in out.decode().split("\0") if p and (ROOT / p).is_file()]


#: references to notes that live outside the repository (spelled so that this file is clean)
OUTSIDE = re.compile("|".join(("\\.\\./" + "shared", "shared/" + "FLUTTER", "FLUTTER" + "_NOTES",
                               "FMI" + "_NOTES")))


def test_nothing_refers_to_notes_outside_the_repository() -> None:
    bad = []
    for path in tracked_files():
        try:
            text = path.read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):
            continue  # binary (figures, FMUs)
        for n, line in enumerate(text.splitlines(), 1):
            if OUTSIDE.search(line):
                bad.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()[:100]}")
    assert not bad, ("cite the publication or docs/verification.md instead of notes outside "
                     "the repository:\n" + "\n".join(bad))


def readme_test_command() -> str:
    """The command of the README's "Tests" block (the bash block that runs pytest)."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```bash\n(.*?)```", readme, flags=re.S)
    commands = [b.strip() for b in blocks if "pytest" in b and "python3 -m venv" in b]
    assert len(commands) == 1, "exactly one README block sets up and runs the tests"
    assert "\n" not in commands[0], "the README's test command is one line"
    return commands[0]


def test_ci_runs_exactly_the_readme_test_command() -> None:
    script = ROOT / ".ci" / "run"
    lines = [ln.strip() for ln in script.read_text(encoding="utf-8").splitlines()]
    body = [ln for ln in lines if ln and not ln.startswith("#")]
    assert body[:2] == ["set -euo pipefail", 'cd "$(dirname "$0")/.."'], body
    assert body[2:] == [readme_test_command()]
    assert script.stat().st_mode & 0o111, ".ci/run must be executable"


def test_the_test_command_lints_type_checks_and_pins() -> None:
    cmd = readme_test_command()
    for part in ("-c constraints.txt", ".venv/bin/ruff check .", ".venv/bin/mypy",
                 ".venv/bin/python -m pytest -q"):
        assert part in cmd, part
    pins = (ROOT / "constraints.txt").read_text(encoding="utf-8")
    for package in ("numpy", "scipy", "matplotlib"):
        assert re.search(rf"^{package}==\d", pins, flags=re.M), package
