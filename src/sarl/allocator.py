"""Keep glibc malloc from returning large freed tensors to the OS after every update.

With default settings glibc serves big allocations with ``mmap`` and unmaps them on free, so each
update re-faults its activations page by page (~12M minor faults per SAR update measured here;
half the wall time of the authors' code, docs/performance.md). ``mallopt`` changes the same three
knobs as ``MALLOC_MMAP_MAX_=0 MALLOC_TRIM_THRESHOLD_=100000000000 MALLOC_TOP_PAD_=1073741824``,
but at run time, so ``sarl`` applies it itself; set ``SARL_MALLOC_TUNING=0`` to keep glibc's
defaults.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import resource

_M_TRIM_THRESHOLD = -1
_M_TOP_PAD = -2
_M_MMAP_MAX = -4
_applied = False


def tune_allocator() -> bool:
    """Apply the settings once per process (glibc only). Returns True when they are in force."""
    global _applied
    if _applied:
        return True
    if os.environ.get("SARL_MALLOC_TUNING", "1") == "0":
        return False
    name = ctypes.util.find_library("c")
    if not name:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (musl, macOS)
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    ok = (
        mallopt(_M_MMAP_MAX, 0) == 1
        and mallopt(_M_TRIM_THRESHOLD, 2**31 - 1) == 1
        and mallopt(_M_TOP_PAD, 1 << 30) == 1
    )
    _applied = ok
    return ok


def minor_faults() -> int:
    """Minor page faults of this process so far."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
