"""The one /proc/cpuinfo parser (study.world.cpu), on sample texts."""

from __future__ import annotations

from study.world.cpu import CpuInfo, parse_cpuinfo, read_cpuinfo

# Two cores of an x86 machine, abridged: every core repeats its model name and flags, and
# "vmx flags" is another line that must not be read as the flags.
X86 = """\
processor\t: 0
vendor_id\t: AuthenticAMD
model name\t: AMD EPYC 7B13
flags\t\t: fpu sse sse2 avx avx2 fma
vmx flags\t: ept vpid
bugs\t\t: sysret_ss_attrs

processor\t: 1
vendor_id\t: AuthenticAMD
model name\t: AMD EPYC 7B13
flags\t\t: fpu sse sse2 avx avx2 fma
"""

# An ARM machine lists neither a "model name" nor "flags" (its line is "Features").
ARM = """\
processor\t: 0
BogoMIPS\t: 243.75
Features\t: fp asimd evtstrm aes pmull sha1 sha2 crc32 atomics
CPU implementer\t: 0x41
"""


def test_the_first_processor_s_model_and_flags_are_read():
    assert parse_cpuinfo(X86) == CpuInfo("AMD EPYC 7B13",
                                         frozenset({"fpu", "sse", "sse2", "avx", "avx2", "fma"}))


def test_a_text_without_them_gives_unknown_and_no_flags():
    assert parse_cpuinfo(ARM) == CpuInfo("unknown", frozenset())
    assert parse_cpuinfo("") == CpuInfo("unknown", frozenset())


def test_a_file_that_cannot_be_read_gives_none(tmp_path):
    path = tmp_path / "cpuinfo"
    assert read_cpuinfo(path) is None
    path.write_text(X86)
    assert read_cpuinfo(path) == parse_cpuinfo(X86)
