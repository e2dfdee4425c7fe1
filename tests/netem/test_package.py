"""netem's face: the docstring names its modules, ``__all__`` is what it offers, and it
imports none of the other packages (README.md, "Layout")."""

from __future__ import annotations

import ast
import pkgutil
from pathlib import Path
from types import ModuleType

import netem

ROOT = Path(netem.__file__).parent


def test_docstring_names_every_module() -> None:
    modules = [m.name for m in pkgutil.iter_modules(netem.__path__) if not m.name.startswith("_")]
    missing = [m for m in modules if f"``{m}``" not in (netem.__doc__ or "")]
    assert not missing


def test_all_is_what_the_package_offers() -> None:
    exported = list(netem.__all__)
    assert len(exported) == len(set(exported)) and all(hasattr(netem, n) for n in exported)
    public = {
        n
        for n, v in vars(netem).items()
        if not n.startswith("_") and not isinstance(v, ModuleType) and n != "annotations"
    }
    assert public <= set(exported)
    # What vehicle_client is written against.
    assert {
        "SharedChannel",
        "LinkTransport",
        "get_profile",
        "LinkError",
        "PROFILES",
        "Transfer",
    } <= set(exported)
    assert list(netem.Transfer.__dataclass_fields__)[:5] == [
        "queue_s", "airtime_s", "latency_s", "retransmissions", "total_s",
    ]  # fmt: skip


def test_imports_neither_fcooper_nor_the_services() -> None:
    banned = ("fcooper", "edge_server", "vehicle_client", "torch")
    for path in sorted(ROOT.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                names = [node.module]
            assert not [n for n in names if n.split(".")[0] in banned], path
