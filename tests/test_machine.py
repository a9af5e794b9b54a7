"""sarl.machine: the CPU name that meta.json and the benchmarks record."""

from __future__ import annotations

from sarl.machine import cpu_model, parse_cpuinfo

TWO_CORES = """processor\t: 0
vendor_id\t: AuthenticAMD
cpu family\t: 25
model\t\t: 17
model name\t: AMD EPYC
stepping\t: 1
flags\t\t: fpu avx2 avx512f avx512_bf16

processor\t: 1
vendor_id\t: AuthenticAMD
cpu family\t: 26
model\t\t: 2
model name\t: Other CPU
"""


def test_parse_cpuinfo_names_the_first_processor_with_family_and_model():
    assert parse_cpuinfo(TWO_CORES) == "AMD EPYC (family 25, model 17)"


def test_parse_cpuinfo_without_family_keeps_the_name_and_without_a_name_gives_none():
    assert parse_cpuinfo("processor\t: 0\nmodel name\t: Some ARM core\n") == "Some ARM core"
    # aarch64 /proc/cpuinfo: no "model name", a numeric "CPU part" instead
    assert parse_cpuinfo("processor\t: 0\nBogoMIPS\t: 50.00\nCPU part\t: 0xd0c\n") is None
    assert parse_cpuinfo("") is None


def test_cpu_model_is_a_nonempty_name_on_this_machine():
    name = cpu_model()
    assert isinstance(name, str) and name.strip() == name and name
