"""The ``sarl`` command: ``sarl train | eval | sweep | report | tsne | records | page | settings``.

Each subcommand lives in its own module exposing ``add_arguments(parser)`` and ``run(args) -> int``;
modules are imported only when their subcommand runs, so ``sarl --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import typing
from typing import Any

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


class _Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose refusals of a choice (a command, ``--engine``) and of an
    unknown flag name the closest valid ones."""

    def _check_value(self, action: argparse.Action, value: Any) -> None:
        try:
            super()._check_value(action, value)
        except argparse.ArgumentError as e:
            from sarl.config.fields import close_names  # (on a refusal only: --help loads no config)

            close = close_names(str(value), action.choices or ())
            hint = f"; did you mean {' or '.join(map(repr, close))}?" if close else ""
            raise argparse.ArgumentError(action, f"{e.message}{hint}") from None

    def refuse_unknown(self, extras: list[str]) -> None:
        """Exit with one line naming the arguments this parser does not know and, for each
        unknown flag, the closest flags it has."""
        from sarl.config.fields import close_names  # (on a refusal only)

        flags = sorted(s for s in self._option_string_actions if s.startswith("--"))
        hints = []
        for arg in extras:
            if arg.startswith("-"):
                name = arg.split("=", 1)[0]
                hints += [f"{' or '.join(close)} for {name}" for close in [close_names(name, flags)] if close]
        hint = ""
        if len(hints) == 1:
            hint = f"; did you mean {hints[0].rsplit(' for ', 1)[0]}?"
        elif hints:
            hint = f"; did you mean {', '.join(hints)}?"
        self.error(f"unrecognized arguments: {' '.join(extras)}{hint}")

    def error(self, message: str) -> typing.NoReturn:
        """One line on stderr (no usage block), pointing at ``--help``; exit status 2."""
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The top-level parser. Only the module of the subcommand ``only`` is imported and adds
    its arguments (``None``: no module; ``sarl --help`` lists the commands from
    :data:`COMMANDS`), so a command's parser costs no other command's imports."""
    parser = _Parser(prog="sarl", description="Distraction-robust RL from pixels: SAR and its baselines.")
    common = _Parser(add_help=False)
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
        if name == only:
            importlib.import_module(module).add_arguments(p)
        p.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``sarl`` console script."""
    argv = sys.argv[1:] if argv is None else argv
    first = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(first if first in COMMANDS else None)
    args, extras = parser.parse_known_args(argv)
    if extras:
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        sub.choices[args.command].refuse_unknown(extras)  # (exits, status 2)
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
    signals = sys.modules.get("sarl.signals")  # (imported by every command that trains)
    if signals is not None and rc == signals.EXIT_INTERRUPTED:
        signals.ignore()
    return rc


if __name__ == "__main__":
    sys.exit(console())
