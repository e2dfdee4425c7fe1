"""The user documentation works: the README's Python runs, and every link lands in the repo.

The README's ``python`` blocks run in order in one namespace, from an empty temporary
directory (so nothing is written into the checkout). Links of README.md and docs/*.md must be
relative, stay inside the repository and name a file or folder that exists; a ``#fragment``
must name a heading of the file it points at.
"""

from __future__ import annotations

import re
from pathlib import Path
from urllib.parse import unquote

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCUMENTS = [README, *sorted((ROOT / "docs").glob("*.md"))]

_FENCE = re.compile(r"^```(\w*)[^\n]*\n(.*?)^```[ \t]*$", re.MULTILINE | re.DOTALL)
_INLINE_CODE = re.compile(r"`[^`\n]*`")
# [text](target) and ![alt](target), with an optional "title"; and [label]: target definitions.
_LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_DEFINITION = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+\"[^\"]*\")?\s*$", re.MULTILINE)
_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:")


def python_blocks(text: str) -> list[str]:
    """The bodies of the ``python`` fenced blocks of ``text``, in order."""
    return [m.group(2) for m in _FENCE.finditer(text) if m.group(1) == "python"]


def links(text: str) -> list[str]:
    """Every link target of ``text``, code blocks and inline code left out."""
    prose = _INLINE_CODE.sub("", _FENCE.sub("", text))
    return [m.group(1) for m in _LINK.finditer(prose)] + _DEFINITION.findall(prose)


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[`*_]", "", heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(path: Path) -> set[str]:
    text = _FENCE.sub("", path.read_text(encoding="utf-8"))
    return {slug(m.group(1)) for m in re.finditer(r"^#{1,6}\s+(.+?)\s*#*\s*$", text, re.MULTILINE)}


def link_problem(document: Path, target: str) -> str | None:
    """Why ``target`` (a link in ``document``) is broken, or None when it is fine."""
    if _SCHEME.match(target) or target.startswith("//"):
        return "points outside the repository (use a relative link to a file in it)"
    path_part, _, fragment = target.partition("#")
    if path_part.startswith("/"):
        return "is absolute; use a path relative to the document"
    resolved = (document.parent / unquote(path_part)).resolve() if path_part else document
    if not resolved.is_relative_to(ROOT):
        return "leaves the repository"
    if not resolved.exists():
        return f"names {resolved.relative_to(ROOT)}, which does not exist"
    if fragment and resolved.suffix == ".md" and fragment not in anchors(resolved):
        return f"names no heading #{fragment} of {resolved.relative_to(ROOT)}"
    return None


def test_readme_has_python_examples() -> None:
    assert python_blocks(README.read_text(encoding="utf-8"))


def test_readme_python_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, object] = {"__name__": "readme"}
    for k, block in enumerate(python_blocks(README.read_text(encoding="utf-8"))):
        exec(compile(block, f"README.md python block {k + 1}", "exec"), namespace)
    assert not list(tmp_path.iterdir()), "the README's example wrote files"


@pytest.mark.parametrize("document", DOCUMENTS, ids=lambda p: str(p.relative_to(ROOT)))
def test_links_resolve_inside_repository(document: Path) -> None:
    text = document.read_text(encoding="utf-8")
    problems = [
        f"{target}: {problem}"
        for target in links(text)
        if (problem := link_problem(document, target)) is not None
    ]
    assert not problems, f"{document.relative_to(ROOT)}:\n" + "\n".join(problems)


@pytest.mark.parametrize(
    ("target", "broken"),
    [
        ("docs/formats.md", False),
        ("benchmarks/results/", False),
        ("README.md#results", False),
        ("#quick-start", False),
        ("README.md#no-such-heading", True),
        ("../elsewhere/notes.md", True),
        ("docs/../../outside.md", True),
        ("https://example.org", True),
        ("/etc/passwd", True),
        ("docs/missing.md", True),
    ],
)
def test_link_checker(target: str, broken: bool) -> None:
    assert (link_problem(README, target) is not None) is broken


def test_link_extraction_skips_code() -> None:
    text = "see [a](x.md) and `[b](y.md)`\n```python\nz = [c](w)\n```\n[d]: v.md\n"
    assert links(text) == ["x.md", "v.md"]


def test_the_readme_metric_table_is_every_metric_the_edge_exports() -> None:
    from prometheus_client import Counter, Gauge, Histogram

    from edge_server.metrics import EdgeMetrics

    kinds = {Counter: "counter", Gauge: "gauge", Histogram: "histogram"}
    exported = {
        m._name: (kinds[type(m)], ", ".join(f"`{label}`" for label in m._labelnames))
        for m in vars(EdgeMetrics()).values()
        if type(m) in kinds
    }
    rows = re.findall(r"^\| `(fcooper_\w+)` \| (\w+) \|([^|]*)\|", README.read_text(), re.M)
    documented = {name: (kind, labels.strip()) for name, kind, labels in rows}
    assert documented == exported
