"""``sarl settings``: every setting, from its one declaration, as the Markdown of docs/config.md
(:mod:`sarl.config.docs`)."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``sarl settings`` (none)."""


def run(args: argparse.Namespace) -> int:
    """Print the page."""
    from sarl.config.docs import settings_markdown
    from sarl.config.methods import DRQ, available_methods, method_spec

    methods = available_methods()
    options = {m: method_spec(m).options for m in methods if m != DRQ}
    print(settings_markdown(methods, options), end="")
    return 0
