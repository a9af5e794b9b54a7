"""What a run or a benchmark ran on: the machine, without importing torch (the rendering
benchmarks and meta.json both name the CPU the same way), and for a run's meta.json the code
revision, the packages and the device (:func:`run_meta`, which imports torch when called)."""

from __future__ import annotations

import datetime as _dt
import os
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any


def parse_cpuinfo(text: str) -> str | None:
    """The first processor's name in a /proc/cpuinfo text, with its x86 family and model.

    Cloud VMs often report only a generic name ("AMD EPYC") for CPUs whose training speed differs
    several times over (an AVX2-only Zen 3 and an AVX-512 Zen 4 are both family 25, told apart by
    the model number; Zen 5 is family 26), so the family and model numbers are appended:
    ``"AMD EPYC (family 25, model 17)"``. Returns None when the text names no model.
    """
    fields: dict[str, str] = {}
    for line in text.splitlines():
        if not line.strip():
            if fields:
                break  # the first processor's block is enough
            continue
        key, sep, value = line.partition(":")
        if sep:
            fields.setdefault(key.strip(), value.strip())
    name = fields.get("model name")
    if not name:
        return None
    family, model = fields.get("cpu family"), fields.get("model")
    if family and model:
        return f"{name} (family {family}, model {model})"
    return name


def cpu_model() -> str:
    """The CPU's model name, family and model (/proc/cpuinfo on Linux), else what ``platform`` knows."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            name = parse_cpuinfo(f.read())
        if name:
            return name
    except OSError:
        pass
    return platform.processor() or platform.machine()


def git_revision() -> dict[str, Any]:
    """The git revision sarl runs from and whether its tracked files have changes (``unknown``
    outside a checkout)."""
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10
        ).stdout.strip()
        dirty = (
            subprocess.run(
                ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
                capture_output=True,
                text=True,
                timeout=10,
            ).stdout.strip()
            != ""
        )
    except (OSError, subprocess.SubprocessError):
        rev, dirty = "", False
    return {"revision": rev or "unknown", "dirty": dirty}


def package_versions() -> dict[str, str]:
    """The installed versions of sarl and the packages its results depend on."""
    from importlib import metadata

    out = {}
    for name in ("sarl", "torch", "numpy", "mujoco", "dm-control", "gymnasium", "highway-env", "carla"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return out


def run_meta(device: Any, bf16_hardware: bool) -> dict[str, Any]:
    """What a run ran on (meta.json, one entry per process): the code, packages, machine and
    device (a ``torch.device``; ``bf16_hardware``: whether it computes bf16 natively), the
    command and when it started."""
    import torch

    return {
        "git": git_revision(),
        "packages": package_versions(),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "host": platform.node(),
        "cpu": cpu_model(),
        "cpu_count": os.cpu_count(),
        "device": str(device),
        "cuda_device": torch.cuda.get_device_name(device) if device.type == "cuda" else None,
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "bf16_hardware": bf16_hardware,
        "torch_threads": torch.get_num_threads(),
        "command": sys.argv,
        "started": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    }
