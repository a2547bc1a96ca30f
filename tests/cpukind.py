"""The CPU kind that pinned result values were measured on, to skip them elsewhere.

Float results (torch matmuls, and through the sampled next states everything after) can
differ in their last bits between CPU kinds: AVX-512 / AMX machines run other kernels than
AVX2 ones. The pinned values were measured on an AMD EPYC with AVX2 and neither avx512f nor
amx_bf16; on any other kind their tests skip rather than fail.
"""

from __future__ import annotations

from pathlib import Path

import pytest

PINNED_KIND = "x86-64 with avx2, without avx512f and amx_bf16 (measured on an AMD EPYC)"


def cpu_flags() -> set[str]:
    """The first processor's flags from /proc/cpuinfo (empty where there is none)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


def on_pinned_kind(flags: set[str] | None = None) -> bool:
    flags = cpu_flags() if flags is None else flags
    return "avx2" in flags and not flags & {"avx512f", "amx_bf16"}


pinned_kind_only = pytest.mark.skipif(
    not on_pinned_kind(), reason=f"values pinned on {PINNED_KIND}; this CPU is another kind"
)
