"""``sarl page PAGE [--check]``: fill a results page's marked tables from reports
(:mod:`sarl.report.page`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from sarl.report.page import fill


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``sarl page``."""
    p.add_argument("page", type=Path, help="a markdown page with '<!-- table: REPORT | HEADING -->' blocks")
    p.add_argument(
        "--check", action="store_true", help="change nothing; exit 1 if a block or number is stale"
    )


def run(args: argparse.Namespace) -> int:
    """Fill (or ``--check``) the page; prints what it did. Exit 1 when ``--check`` finds a stale
    table, or when a number of the prose is in none of the reports (no command can fix those)."""
    from sarl.files import write_atomic

    got = fill(args.page)
    if not args.check and got.changed:
        write_atomic(args.page, got.text)
    for line in (got.stale if args.check else []) + got.stray:
        print(f"{args.page}: {line}")
    if args.check:
        verdict = "stale: run `sarl page` on it" if got.stale else "every table is its report's"
        print(f"{args.page}: {got.blocks} tables, {verdict}")
    else:
        print(f"{args.page}: {got.blocks} tables, {len(got.stale)} rewritten")
    return 1 if got.stray or (args.check and got.stale) else 0
