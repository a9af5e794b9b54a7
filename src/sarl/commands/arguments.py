"""Arguments that several commands take alike."""

from __future__ import annotations

import argparse


def add_import(p: argparse.ArgumentParser, what: str) -> None:
    """``--import MODULE`` (repeatable, into ``args.imports``): the module of a method of one's
    own, imported before anything else; ``what`` says what the command then does with it."""
    p.add_argument(
        "--import",
        dest="imports",
        action="append",
        default=[],
        metavar="MODULE",
        help=f"import MODULE first, the module of a method of one's own, which registers it: {what} "
        "(repeatable; docs/own_method.md)",
    )


def add_threads(p: argparse.ArgumentParser) -> None:
    """``--threads N`` (into ``args.threads``, None when not given): the CPU threads the command
    computes with (:func:`limit_threads`)."""
    p.add_argument(
        "--threads",
        type=int,
        default=None,
        metavar="N",
        help="CPU threads of torch and of the numeric libraries (OpenMP, BLAS) for this command "
        "(default: theirs, every core); 1 beside training runs that have the cores",
    )


#: The variables the numeric libraries read their thread count from when they load.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def limit_threads(n: int | None) -> None:
    """Compute with ``n`` CPU threads for the rest of the process (``None``: leave every library
    at its own count): torch's intra-op pool, the OpenMP and BLAS pools loaded already
    (``threadpoolctl``) and, through :data:`THREAD_VARIABLES`, those loaded later and any child
    process. Raises ValueError for ``n < 1``."""
    if n is None:
        return
    if n < 1:
        raise ValueError(f"--threads {n}: give a number of threads of at least 1")
    import os

    import torch
    from threadpoolctl import threadpool_limits

    for name in THREAD_VARIABLES:
        os.environ[name] = str(n)
    torch.set_num_threads(n)
    threadpool_limits(limits=n)
