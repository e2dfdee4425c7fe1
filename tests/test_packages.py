"""The house a newcomer reads: package docstrings and exports match the modules that are there,
and the runtime core never imports the offline lab (README.md, "Layout")."""

from __future__ import annotations

import ast
import importlib
import pkgutil
from pathlib import Path
from types import ModuleType

import pytest

import fcooper

ROOT = Path(fcooper.__file__).parent
PACKAGES = [
    "fcooper",
    "fcooper.area",
    "fcooper.codec",
    "fcooper.frames",
    "fcooper.lab",
    "fcooper.model",
    "fcooper.sim",
]
# What a vehicle and the edge run; none of it may import fcooper.lab (or the CLI's tooling).
RUNTIME = [
    "geometry",
    "frames",
    "voxel",
    "model",
    "fusion",
    "reducers",
    "codec",
    "vehicle",
    "edge",
    "area",
    "cooperative",
    "signing",
    "errors",
]
TOOLING = ("fcooper.lab", "fcooper.cli", "typer", "rich", "matplotlib")


def _public_modules(package: ModuleType) -> list[str]:
    return [m.name for m in pkgutil.iter_modules(package.__path__) if not m.name.startswith("_")]


@pytest.mark.parametrize("name", PACKAGES)
def test_docstring_names_every_module(name: str) -> None:
    package = importlib.import_module(name)
    doc = package.__doc__ or ""
    missing = [m for m in _public_modules(package) if f"``{m}``" not in doc and m != "__main__"]
    assert not missing, f"{name}'s docstring does not mention {missing}"


@pytest.mark.parametrize("name", [p for p in PACKAGES if p != "fcooper.lab"])
def test_all_is_what_the_package_offers(name: str) -> None:
    package = importlib.import_module(name)
    exported = list(package.__all__)
    assert exported == sorted(set(exported), key=exported.index), "duplicates in __all__"
    assert all(hasattr(package, n) for n in exported)
    public = {
        n
        for n, v in vars(package).items()
        if not n.startswith("_") and not isinstance(v, ModuleType) and n not in ("annotations",)
    }
    assert public <= set(exported), f"{name} offers {sorted(public - set(exported))} unexported"


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            out.add(node.module)
    return out


def test_the_runtime_core_never_imports_the_lab() -> None:
    offenders = []
    for name in RUNTIME:
        target = ROOT / name
        files = sorted(target.rglob("*.py")) if target.is_dir() else [ROOT / f"{name}.py"]
        assert files and files[0].exists(), name
        for path in files:
            bad = [m for m in _imports(path) if m.startswith(TOOLING)]
            if bad:
                offenders.append(f"{path.relative_to(ROOT.parent)}: {bad}")
    assert not offenders, offenders


@pytest.mark.parametrize(
    ("module", "program"),
    [
        ("fcooper.cli", "fcooper"),
        ("edge_server.cli", "edge-server"),
        ("vehicle_client.cli", "vehicle-client"),
        ("netem.cli", "netem"),
    ],
)
def test_every_command_line_tells_its_version(module: str, program: str) -> None:
    from typer.testing import CliRunner

    result = CliRunner().invoke(importlib.import_module(module).app, ["--version"])
    assert result.exit_code == 0 and result.output == f"{program} {fcooper.__version__}\n"
