"""The layers of docs/architecture.md: which package may import which, and where DOLFINx enters.

Imports are read from the source (every ``import`` statement, those inside functions too), so a
lazy import that breaks the layering is caught as well as a top-level one.
"""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("biomassfe", "constitutive", "meshes")

# what each unit may import besides itself (docs/architecture.md, "Layers")
ALLOWED = {
    "constitutive": set(),
    "meshes": set(),
    "recordings": set(),
    "fem.kernels": {"constitutive", "meshes"},
    "fem": {"fem.kernels", "constitutive", "meshes"},
    "solver": {"fem", "fem.kernels", "constitutive", "meshes"},
    "scenarios": {"solver", "fem", "fem.kernels", "constitutive", "meshes"},
    "lab": {"recordings", "constitutive"},
    "calibration": {"lab", "recordings", "constitutive"},
    "diagnose": {"calibration", "lab", "recordings", "constitutive"},
}
DOLFINX_FAMILY = {"dolfinx", "ufl", "basix", "petsc4py", "ffcx"}
SHIM = "biomassfe/fem/compat.py"


def unit(module: str) -> str:
    """The layer unit a dotted module name belongs to ("cli" for every command front)."""
    parts = module.split(".")
    if parts[0] != "biomassfe":
        return parts[0]
    if len(parts) == 1:
        return "biomassfe"
    if parts[1] in ("cli", "cli_checks") or parts[-1] == "cli":
        return "cli"
    if parts[1] == "fem" and len(parts) > 2 and parts[2] == "kernels":
        return "fem.kernels"
    return parts[1]


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in a file, relative ones resolved."""
    module = _module_name(path)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module
            found.append((node.lineno, name))
            # "from . import x" and "from biomassfe import x" import the submodule x
            if node.module is None or name in PACKAGES:
                found += [(node.lineno, f"{name}.{alias.name}") for alias in node.names]
    return found


def _sources() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


def test_every_module_has_a_layer():
    units = {unit(_module_name(p)) for p in _sources()}
    assert units - set(ALLOWED) <= {"cli", "biomassfe"}, units - set(ALLOWED)


def test_imports_point_downward_only():
    wrong = []
    for path in _sources():
        src = unit(_module_name(path))
        if src in ("cli", "biomassfe"):
            continue  # the command fronts and the package root may import any layer
        for line, name in _imports(path):
            if name.split(".")[0] not in PACKAGES or name in PACKAGES:
                continue
            dst = unit(name)
            if dst != src and dst not in ALLOWED[src]:
                wrong.append(f"{path.relative_to(ROOT)}:{line} ({src}) imports {name} ({dst})")
    assert not wrong, "\n".join(wrong)


def test_dolfinx_is_imported_only_through_the_shim():
    direct = [f"{path.relative_to(ROOT)}:{line} imports {name}"
              for path in _sources() for line, name in _imports(path)
              if name.split(".")[0] in DOLFINX_FAMILY and str(path.relative_to(ROOT)) != SHIM]
    assert not direct, "\n".join(direct)


@pytest.mark.parametrize("modules", [
    "constitutive, meshes, biomassfe.recordings, biomassfe.lab, biomassfe.calibration, "
    "biomassfe.diagnose, biomassfe.fem.kernels",
])
def test_the_fast_path_runs_without_dolfinx(modules):
    """The lab, calibration and the element-level diagnosis must not pull DOLFINx in."""
    code = (f"import {modules}; import sys; "
            f"bad = sorted(m for m in {sorted(DOLFINX_FAMILY)!r} if m in sys.modules); "
            "print(bad); raise SystemExit(1 if bad else 0)")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
