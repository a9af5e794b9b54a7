"""pyproject.toml's ranges against requirements/lock.txt (what the suite runs with): each
dependency's lower bound is the locked version, upper bounds only where a comment names the
break, the lock pins everything with hashes and names the CPU torch wheel."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
LOCK_TEXT = (ROOT / "requirements" / "lock.txt").read_text()


def _lock() -> dict[str, tuple[Version, list[str]]]:
    """``{name: (version, hashes)}`` of the lock."""
    out = {}
    for entry in re.split(r"\n(?=\S)", LOCK_TEXT):
        m = re.match(r"([A-Za-z0-9_.\-]+)==(\S+)", entry)
        if m:
            out[canonicalize_name(m[1])] = (Version(m[2]), re.findall(r"--hash=sha256:([0-9a-f]{64})", entry))
    return out


def _requirements() -> list[Requirement]:
    reqs = [Requirement(r) for r in PYPROJECT["project"]["dependencies"]]
    for items in PYPROJECT["project"]["optional-dependencies"].values():
        reqs += [Requirement(r) for r in items if not r.startswith("sarl[")]
    return reqs


def test_every_range_starts_at_the_locked_version():
    lock = _lock()
    for req in _requirements():
        name = canonicalize_name(req.name)
        assert name in lock, f"{req.name} is not in requirements/lock.txt: run bash scripts/lock.sh"
        locked = lock[name][0]
        assert req.specifier.contains(locked, prereleases=True), f"{req}: the lock has {locked}"
        lower = [s for s in req.specifier if s.operator == ">="]
        assert len(lower) == 1, f"{req}: one lower bound (>=), the tested version"
        assert Version(lower[0].version) == Version(locked.base_version), f"{req}: the lock has {locked}"
        assert all(s.operator in (">=", "<") for s in req.specifier), req


def test_upper_bounds_are_only_the_named_breaks():
    reqs = _requirements()
    capped = {canonicalize_name(r.name) for r in reqs if any(s.operator == "<" for s in r.specifier)}
    assert capped == {"pandas"}
    text = (ROOT / "pyproject.toml").read_text()
    assert "pandas 3 breaks arch" in text  # the comment naming the break
    assert PYPROJECT["project"]["requires-python"] == ">=3.11"


def test_the_lock_pins_everything_with_hashes_and_the_cpu_torch():
    lock = _lock()
    assert len(lock) > 50
    assert all(hashes for _, hashes in lock.values()), [n for n, (_, h) in lock.items() if not h]
    torch_version, torch_hashes = lock["torch"]
    assert torch_version.local == "cpu" and len(torch_hashes) == 1, (torch_version, torch_hashes)
    assert "-e " not in LOCK_TEXT and "sarl" not in lock
