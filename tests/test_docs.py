"""The documentation's examples run as written."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def python_blocks(page: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S)


@pytest.mark.parametrize("page", ["extending.md", "milp.md"])
def test_examples_run(page: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(ROOT)
    blocks = python_blocks(ROOT / "docs" / page)
    assert blocks, f"docs/{page} has no python examples"
    namespace: dict[str, object] = {"__name__": f"docs_{page}"}
    for block in blocks:
        # dont_inherit: the examples run as a user runs them, without this file's __future__
        exec(compile(block, f"docs/{page}", "exec", dont_inherit=True), namespace)


def test_no_document_carries_a_path_of_the_machine_it_was_written_on() -> None:
    machine_path = re.compile(r"(?<![\w.~])/(?:work|tmp|root|home|Users)/\w")
    pages = [ROOT / "README.md", *(ROOT / "docs").rglob("*.md"),
             *(p for p in (ROOT / "benchmarks").rglob("*")
               if p.suffix in {".md", ".txt", ".py", ".toml"})]
    found = [f"{page.relative_to(ROOT)}:{n}" for page in pages
             for n, line in enumerate(page.read_text(errors="replace").splitlines(), 1)
             if machine_path.search(line)]
    assert not found, f"machine paths in {', '.join(found)}"


def test_every_module_says_its_one_idea_in_its_first_docstring_line() -> None:
    import ast

    unsaid = []
    for path in sorted((ROOT / "src" / "missionopt").rglob("*.py")):
        doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8")))
        first = doc.splitlines()[0].rstrip() if doc else ""
        if not first.endswith((".", ".)")):
            unsaid.append(f"{path.relative_to(ROOT)}: {first or 'no docstring'}")
    assert not unsaid, "\n".join(unsaid)
