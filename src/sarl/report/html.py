"""A tiny document model rendered twice: Markdown (images linked) and self-contained HTML.

The report is built once as a list of blocks; :func:`to_markdown` links images by file name,
:func:`to_html` embeds the same PNG bytes as ``data:image/png;base64`` URIs, so report.html needs
no other file.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Sequence
from dataclasses import dataclass, field


@dataclass
class Heading:
    """A section title (level 1-4)."""

    text: str
    level: int = 2


@dataclass
class Paragraph:
    """A paragraph of plain text (Markdown ``**bold**`` and `` `code` `` kept as is in .md)."""

    text: str


@dataclass
class Table:
    """A table: a header row and body rows of strings; ``bold`` holds (row, col) cells to embolden."""

    header: Sequence[str]
    rows: Sequence[Sequence[str]]
    bold: set[tuple[int, int]] = field(default_factory=set)


@dataclass
class Image:
    """A PNG figure: ``name`` is its file name next to report.md; ``png`` its bytes."""

    name: str
    png: bytes
    alt: str = ""


Block = Heading | Paragraph | Table | Image


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|")


def to_markdown(blocks: Sequence[Block]) -> str:
    """Markdown text of ``blocks``; images become ``![alt](name)`` links."""
    out: list[str] = []
    for b in blocks:
        if isinstance(b, Heading):
            out.append(f"{'#' * b.level} {b.text}\n")
        elif isinstance(b, Paragraph):
            out.append(f"{b.text}\n")
        elif isinstance(b, Table):
            out.append("| " + " | ".join(_md_cell(h) for h in b.header) + " |")
            out.append("|" + "|".join("---" for _ in b.header) + "|")
            for i, row in enumerate(b.rows):
                cells = [f"**{_md_cell(c)}**" if (i, j) in b.bold else _md_cell(c) for j, c in enumerate(row)]
                out.append("| " + " | ".join(cells) + " |")
            out.append("")
        elif isinstance(b, Image):
            out.append(f"![{b.alt or b.name}]({b.name})\n")
        else:  # pragma: no cover - exhaustive
            raise TypeError(f"unknown block {b!r}")
    return "\n".join(out).rstrip() + "\n"


_CSS = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; margin: 2em auto;
       max-width: 1200px; padding: 0 1em; color: #222; }
table { border-collapse: collapse; margin: 0.6em 0 1.4em; font-size: 0.92em; }
th, td { border: 1px solid #ccc; padding: 0.3em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
th { background: #f2f2f2; }
img { max-width: 100%; margin: 0.4em 0 1.2em; }
code { background: #f5f5f5; padding: 0 0.2em; }
"""


def _inline(text: str) -> str:
    """Escape ``text`` and turn Markdown `` `code` `` and ``**bold**`` into HTML."""
    parts = html.escape(text).split("`")
    s = "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))
    bold = s.split("**")
    return "".join(f"<b>{p}</b>" if i % 2 else p for i, p in enumerate(bold))


def to_html(blocks: Sequence[Block], title: str) -> str:
    """A self-contained HTML page of ``blocks`` (PNGs inlined as base64 data URIs)."""
    out = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title>",
        f"<style>{_CSS}</style></head><body>",
    ]
    for b in blocks:
        if isinstance(b, Heading):
            level = min(max(b.level, 1), 6)
            out.append(f"<h{level}>{_inline(b.text)}</h{level}>")
        elif isinstance(b, Paragraph):
            out.append(f"<p>{_inline(b.text)}</p>")
        elif isinstance(b, Table):
            out.append(
                "<table><thead><tr>"
                + "".join(f"<th>{_inline(h)}</th>" for h in b.header)
                + "</tr></thead><tbody>"
            )
            for i, row in enumerate(b.rows):
                cells = "".join(
                    f"<td><b>{html.escape(c)}</b></td>" if (i, j) in b.bold else f"<td>{html.escape(c)}</td>"
                    for j, c in enumerate(row)
                )
                out.append(f"<tr>{cells}</tr>")
            out.append("</tbody></table>")
        elif isinstance(b, Image):
            data = base64.b64encode(b.png).decode("ascii")
            out.append(f'<img alt="{html.escape(b.alt or b.name)}" src="data:image/png;base64,{data}">')
        else:  # pragma: no cover - exhaustive
            raise TypeError(f"unknown block {b!r}")
    out.append("</body></html>")
    return "\n".join(out) + "\n"
