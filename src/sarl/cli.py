"""The ``sarl`` command: ``sarl train | eval | sweep | report | tsne | records | page | settings``.

Each subcommand lives in its own module exposing ``add_arguments(parser)`` and ``run(args) -> int``;
modules are imported only when their subcommand runs, so ``sarl --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from sarl.errors import SetupError

#: subcommand -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "train": ("sarl.commands.train", "train an agent; writes a run directory"),
    "eval": ("sarl.commands.evaluate", "evaluate a run's checkpoint on train or unseen backgrounds"),
    "sweep": ("sarl.commands.sweep", "run methods x tasks x seeds (local pool or Ray)"),
    "report": ("sarl.commands.report", "tables, curves, decay and IQM from run directories"),
    "tsne": ("sarl.commands.tsne", "t-SNE of latents over swapped backgrounds, one panel per run"),
    "records": ("sarl.commands.records", "copy the records of finished runs (no checkpoints) for results/"),
    "page": (
        "sarl.commands.page",
        "fill a markdown page's marked tables from sarl reports (--check: verify)",
    ),
    "settings": (
        "sarl.commands.settings",
        "every setting: type, default, valid values, resume, doc (docs/config.md)",
    ),
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The top-level parser; with ``only`` just that subcommand's module is imported."""
    parser = argparse.ArgumentParser(
        prog="sarl", description="Distraction-robust RL from pixels: SAR and its baselines."
    )
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--verbose",
        action="store_true",
        default=argparse.SUPPRESS,
        help="show everything, including the known third-party noise sarl filters (sarl.quiet.KNOWN_NOISE)",
    )
    parser.add_argument("--verbose", action="store_true", help="(also accepted after the command)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_, parents=[common])
        if only is None or name == only:
            importlib.import_module(module).add_arguments(p)
        p.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``sarl`` console script."""
    argv = sys.argv[1:] if argv is None else argv
    first = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(first if first in COMMANDS else None)
    args = parser.parse_args(argv)
    if args.verbose:
        from sarl.quiet import set_verbose

        set_verbose(True)
    mod = importlib.import_module(args._module)
    try:
        return int(mod.run(args) or 0)
    except (ValueError, FileNotFoundError, FileExistsError, SetupError) as e:
        # Bad input or a missing piece of the machine: one clear line, no traceback (set
        # SARL_DEBUG=1 for it). Any other error (a RuntimeError from torch, e.g. out of memory)
        # is a fault and keeps its traceback.
        import os

        if os.environ.get("SARL_DEBUG"):
            raise
        print(f"sarl {args.command}: error: {e}", file=sys.stderr)
        return 2


def console() -> int:
    """The ``sarl`` console script: :func:`main`, and after an interrupted run (exit status 75,
    its checkpoint written) SIGTERM and SIGINT ignored while the process exits. The interpreter's
    shutdown puts handled signals back to their default action, so a second signal arriving then
    would otherwise kill the process with no exit status of its own."""
    rc = main()
    train = sys.modules.get("sarl.train")  # (imported by every command that trains)
    if train is not None and rc == train.EXIT_INTERRUPTED:
        import signal

        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, signal.SIG_IGN)
    return rc


if __name__ == "__main__":
    sys.exit(console())
