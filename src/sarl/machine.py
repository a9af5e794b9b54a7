"""What machine a run or a benchmark ran on, without importing torch (the rendering benchmarks
and meta.json both name the CPU the same way)."""

from __future__ import annotations

import platform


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
