"""``sarl page PAGE [--check]``: a results page whose tables come from ``sarl report``, not a keyboard.

A hand-written markdown page (``docs/results.md``) marks where a report's table goes::

    <!-- table: results/anchor/report.md | Every evaluation > cartpole-swingup, drq, clean backgrounds -->
    (the table: filled in by ``sarl page``)
    <!-- end table -->

The marker names a ``report.md`` (relative to the page's folder, or to the current directory)
and a heading path in it: a ``##`` heading, or ``##`` > ``###``; the block becomes the first
markdown table under that heading, verbatim (``... #2``: the second). ``sarl page PAGE``
rewrites the blocks (the rest of the page is left as it is; the file is replaced atomically);
``--check`` changes nothing and exits 1 naming each block that differs from its report. Both
also name each ``mean ± std`` and ``value [lo, hi]`` of the page's prose (with decimals, as the
reports print them; not the paper's integers) that none of its reports holds: a number typed
from an older report, or mistyped.

Each report comes from ``sarl report results/<experiment> --out docs/results/<experiment>``,
which rebuilds it from the committed records (bootstrap seed 0), so the page's tables trace to
real runs by two commands.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

_MARKER = re.compile(r"^<!-- table: (?P<report>[^|]+?) \| (?P<heading>.+?) -->$")
_END = "<!-- end table -->"
#: a mean ± std or a value [CI] as the reports print them (with decimals: not the paper's integers)
_NUMBERS = re.compile(r"\d+\.\d+ ± \d+\.\d+|\d+\.\d+ \[\d+\.\d+, \d+\.\d+\]")


@dataclass(frozen=True)
class Block:
    """One marked table of a page: lines ``start`` (the marker) to ``end`` (its end marker)."""

    report: str
    heading: str
    start: int
    end: int


def report_tables(text: str) -> dict[str, list[list[str]]]:
    """The tables under each heading of a report, in order: keys ``"Section"`` (a ``##``
    heading) and ``"Section > Sub"`` (a ``###`` under it); values, each table's lines."""
    out: dict[str, list[list[str]]] = {}
    section = key = None
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if line.startswith("## "):
            section = key = line[3:].strip()
        elif line.startswith("### ") and section is not None:
            key = f"{section} > {line[4:].strip()}"
        elif line.startswith("|") and key is not None and not (i > 0 and lines[i - 1].startswith("|")):
            j = i
            while j < len(lines) and lines[j].startswith("|"):
                j += 1
            out.setdefault(key, []).append(lines[i:j])
    return out


def report_table(tables: dict[str, list[list[str]]], heading: str) -> list[str] | None:
    """The table a marker's ``heading`` names: the first under it, or the n-th with ``" #n"``."""
    m = re.fullmatch(r"(?P<key>.+?) #(?P<n>[1-9]\d*)", heading)
    key, n = (m["key"], int(m["n"])) if m else (heading, 1)
    found = tables.get(key, [])
    return found[n - 1] if n <= len(found) else None


def find_blocks(page: str) -> list[Block]:
    """The marked blocks of ``page`` (``ValueError`` for a marker without its end)."""
    lines, blocks, i = page.splitlines(), [], 0
    while i < len(lines):
        m = _MARKER.match(lines[i].strip())
        if m is None:
            if lines[i].strip() == _END:
                raise ValueError(
                    f"line {i + 1}: '{_END}' without a '<!-- table: REPORT | HEADING -->' before it"
                )
            i += 1
            continue
        end = next((j for j in range(i + 1, len(lines)) if lines[j].strip() == _END), None)
        nested = next((j for j in range(i + 1, end or len(lines)) if _MARKER.match(lines[j].strip())), None)
        if end is None or nested is not None:
            raise ValueError(
                f"line {i + 1}: the table marker has no '{_END}' after it (before the next marker)"
            )
        blocks.append(Block(m["report"].strip(), m["heading"].strip(), i, end))
        i = end + 1
    return blocks


def _report_path(name: str, page: Path) -> Path:
    for base in (page.parent, Path.cwd()):
        if (base / name).is_file():
            return base / name
    raise FileNotFoundError(
        f"{page}: no report {name} (looked beside the page and in {Path.cwd()}); "
        "build it with `sarl report results/<experiment> --out <its folder>`"
    )


@dataclass
class Filled:
    """What :func:`fill` found: the page with every block set to its report's table, whether
    that differs from the page as it is, its number of blocks, the blocks that differed from
    their report, and the numbers of the page's prose that none of its reports holds."""

    text: str
    changed: bool
    blocks: int
    stale: list[str]
    stray: list[str]


def fill(page_path: Path) -> Filled:
    """Set every block of the page at ``page_path`` to its report's table (the file is not
    written) and check the prose's numbers (module docstring)."""
    page = page_path.read_text()
    lines = page.splitlines()
    blocks = find_blocks(page)
    reports: dict[str, tuple[str, dict[str, list[list[str]]]]] = {}  # name -> (text, its tables)
    stale: list[str] = []
    out: list[str] = []
    pos = 0
    for b in blocks:
        if b.report not in reports:
            text = _report_path(b.report, page_path).read_text()
            reports[b.report] = text, report_tables(text)
        tables = reports[b.report][1]
        table = report_table(tables, b.heading)
        if table is None:
            have = "; ".join(f"{k} ({len(v)})" if len(v) > 1 else k for k, v in tables.items())
            raise ValueError(
                f"{page_path}:{b.start + 1}: {b.report} has no table '{b.heading}'; its tables: {have}"
            )
        out += lines[pos : b.start + 1] + table
        if lines[b.start + 1 : b.end] != table:
            stale.append(f"line {b.start + 1}: the table differs from {b.report} '{b.heading}'")
        pos = b.end
    out += lines[pos:]
    inside = {k for b in blocks for k in range(b.start, b.end + 1)}
    prose = "\n".join(line for k, line in enumerate(lines) if k not in inside)
    held = set(_NUMBERS.findall("\n".join(text for text, _ in reports.values())))
    stray = [
        f"'{n}' is in the page's text but in none of its reports"
        for n in sorted(set(_NUMBERS.findall(prose)) - held)
    ]
    new = "\n".join(out) + ("\n" if page.endswith("\n") else "")
    return Filled(new, new != page, len(blocks), stale, stray)
