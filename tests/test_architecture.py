"""docs/architecture.md's layer diagram against the code: every import of a sarl module (at the
top of a file or inside a function, absolute or relative) goes to a part on a lower floor or stays
inside its own part, and every part of the package stands on the diagram."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "sarl"
_PART = re.compile(r"^[a-z_]+(\.py|/)$")


def floors() -> dict[str, int]:
    """Part (``train.py``, ``envs/``) -> floor, read from the diagram's block: each line is a
    floor number, then the parts that stand on it, then (after them) a description."""
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    block = text.split("## Layers", 1)[1].split("```", 2)[1]
    out: dict[str, int] = {}
    for line in block.strip().splitlines():
        number, *words = line.split()
        for word in words:
            if not _PART.match(word):
                break
            assert word not in out, f"{word} stands on two floors of the diagram"
            out[word] = int(number)
    return out


def part_of(module: str) -> str | None:
    """The part a dotted module of sarl belongs to: ``sarl.envs.dmc`` -> ``envs/``,
    ``sarl.train`` -> ``train.py``; ``None`` for the package itself (its ``__init__``)."""
    names = module.split(".")[1:]
    if not names:
        return None
    return f"{names[0]}/" if (SRC / names[0]).is_dir() else f"{names[0]}.py"


def imports_of(path: Path) -> list[tuple[int, str]]:
    """``(line, module)`` for every sarl module ``path`` imports (``from sarl.x import y`` names
    both ``sarl.x`` and ``sarl.x.y``, since ``y`` may be a module; relative imports resolved)."""
    package = ["sarl", *path.relative_to(SRC).parent.parts]  # what a relative import of level 1 names
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "sarl"]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join([*package[: len(package) - (node.level - 1)], *([base] if base else [])])
            if base.split(".")[0] == "sarl":
                found.append((node.lineno, base))
                found += [(node.lineno, f"{base}.{a.name}") for a in node.names]
    return found


def test_every_part_of_the_package_stands_on_the_diagram():
    on = floors()
    parts = {f"{p.name}/" if p.is_dir() else p.name for p in SRC.iterdir() if p.name != "__init__.py"}
    parts -= {p for p in parts if p.startswith(("__pycache__", "."))}
    assert sorted(parts - set(on)) == [], "parts of src/sarl missing from docs/architecture.md"
    assert sorted(set(on) - parts) == [], "the diagram names parts src/sarl does not have"


@pytest.mark.parametrize("path", sorted(SRC.rglob("*.py")), ids=lambda p: str(p.relative_to(SRC)))
def test_each_import_goes_to_a_lower_floor_or_stays_in_its_part(path: Path):
    on = floors()
    mine = part_of(".".join(["sarl", *path.relative_to(SRC).with_suffix("").parts]))
    if mine is None or mine == "__init__.py":
        return  # the package's face: it registers the Gymnasium ids
    wrong = []
    for line, module in imports_of(path):
        target = part_of(module)
        if target is None or target == mine or not (SRC / target.rstrip("/")).exists():
            continue  # the package itself, its own part, or a name that is not a module
        if on[target] >= on[mine]:
            wrong.append(f"line {line}: {module} ({target}, floor {on[target]})")
    assert wrong == [], f"{mine} (floor {on[mine]}) imports upward or sideways: {wrong}"


def test_the_reader_sees_lazy_and_relative_imports():
    """The check misses nothing it must see: an import inside a function, a relative one from
    inside a subpackage, and a module imported by name from its package."""
    registry = [m for _, m in imports_of(SRC / "config" / "methods" / "registry.py")]
    assert "sarl.config.fields" in registry  # `from ..fields import ...`
    engines = [m for _, m in imports_of(SRC / "sweep" / "engines.py")]
    assert "sarl.train" in engines  # imported inside a function
    assert "sarl.signals" in engines  # `from sarl import signals`
    assert part_of("sarl.envs.dmc") == "envs/" and part_of("sarl.train") == "train.py"
    assert part_of("sarl") is None
