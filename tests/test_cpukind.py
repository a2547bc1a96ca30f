"""tests/cpukind.py: which CPUs the pinned result values are checked on."""

from tests.cpukind import cpu_flags, on_pinned_kind


def test_pinned_kind_is_avx2_without_avx512_or_amx() -> None:
    assert on_pinned_kind({"sse2", "avx2", "fma"})
    assert not on_pinned_kind({"avx2", "avx512f"})
    assert not on_pinned_kind({"avx2", "amx_bf16"})
    assert not on_pinned_kind(set())  # no /proc/cpuinfo (or not x86): skip, never guess
    assert isinstance(cpu_flags(), set)
