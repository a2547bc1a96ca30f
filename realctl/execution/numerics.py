"""Portable numerics: the process settings that make a FrozenLake cell's floats the same on
every x86 CPU kind with AVX2 (an Intel with AVX-512 / AMX, an AVX2-only AMD EPYC).

Why: torch, MKL and numpy pick their kernels by instruction set when the process starts. A
kernel of another vector width sums in another order, so the first model fit of a FrozenLake
cell differs in the 7th digit between kinds (model/cosine at 100 samples 0.5548476 on an AVX2 AMD
against 0.5548487 on an AMX Intel), and the argmax-driven Q-learning amplifies that into other
policies (the paper grid's fig2 differed in 590 of 600 rows). Measured on the AVX2 AMD, which of
these changes a cell's numbers there: torch's kernel set (``ATEN_CPU_CAPABILITY=default`` does)
and MKL's code branch (``MKL_CBWR=COMPATIBLE`` does); oneDNN's cap and numpy's dispatch do not.

So a portable cell's process starts with
- ``ATEN_CPU_CAPABILITY=avx2``: torch's AVX2 kernels, the same machine code on every CPU with
  AVX2 (the AVX2 AMD's own default, so torch there is unchanged);
- ``MKL_CBWR=COMPATIBLE``: MKL's one code branch documented to give the same results on Intel
  and non-Intel processors (its AVX2 branch is not: on a non-Intel CPU MKL falls back to AUTO);
- ``ONEDNN_MAX_CPU_ISA=AVX2`` and numpy's AVX-512 dispatch off (``NPY_DISABLE_CPU_FEATURES``,
  only the groups this CPU has, since numpy warns about any other): no effect on the AVX2 AMD,
  where these paths do not exist; on an AVX-512 CPU they keep those libraries on the code the
  AMD runs.

These must be in the environment before torch and numpy load (they are read once), so the
runner starts a portable cell's process (fork server, spawned worker, Ray task's worker) with
them. A library caller wanting the same numbers sets `portable_env()` before importing torch.
The worker records what is in effect (`in_effect`) as the run's realctl.numerics tag. The cost is
nil at FrozenLake's sizes (bench/frozenlake.py measures it). CartPole/Pendulum cells keep the
machine's fastest kernels (their bf16 fits need AMX / AVX-512): bitwise identity across kinds is
not offered there; `realctl report compare` of two stores tests their equivalence.
"""

from __future__ import annotations

import ctypes
import os
from collections.abc import Iterable
from typing import Any

PORTABLE = "portable"
NATIVE = "native"
NUMERICS = (PORTABLE, NATIVE)

_BASE_ENV = {
    "ATEN_CPU_CAPABILITY": "avx2",
    "MKL_CBWR": "COMPATIBLE",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
}
# numpy's dispatch groups above AVX2 (numpy >= 2.3 names; older ones named AVX512F, ...).
_NUMPY_ABOVE_AVX2 = ("X86_V4", "AVX512F", "AVX512CD", "AVX512_SKX", "AVX512_CLX", "AVX512_CNL")
_NUMPY_ABOVE_AVX2_PREFIX = "AVX512"
# mkl_cbwr.h: mkl_cbwr_get(MKL_CBWR_BRANCH) returns the branch in effect.
_MKL_CBWR_BRANCH = 1
_MKL_BRANCHES = {
    0: "OFF",
    1: "OFF",  # MKL_CBWR_BRANCH_OFF: no branch set
    2: "AUTO",
    3: "COMPATIBLE",
    4: "SSE2",
    8: "SSE4_2",
    9: "AVX",
    10: "AVX2",
    12: "AVX512_MIC",
    13: "AVX512",
    14: "AVX512_MIC_E1",
    15: "AVX512_E1",
}


def is_portable(config: Any) -> bool:
    """Whether a cell's config (dataclass, or its dict in a worker spec) asks for portable
    numerics (FrozenLake's `numerics` field)."""
    value = config.get("numerics") if isinstance(config, dict) else getattr(config, "numerics", "")
    return value == PORTABLE


def portable_env() -> dict[str, str]:
    """The environment a portable cell's process starts with (see the module doc)."""
    env = dict(_BASE_ENV)
    above = _numpy_features_above_avx2()
    if above:
        env["NPY_DISABLE_CPU_FEATURES"] = ",".join(above)
    return env


def process_env(configs: Iterable[Any]) -> dict[str, str]:
    """The extra environment for a process that runs cells of these configs: the portable
    settings if any of them asks for it (a process serves one grid, hence one env)."""
    return portable_env() if any(is_portable(c) for c in configs) else {}


def _numpy_features_above_avx2() -> list[str]:
    try:
        from numpy._core import _multiarray_umath as um
    except ImportError:  # numpy < 2
        from numpy.core import _multiarray_umath as um  # type: ignore[no-redef]
    have = getattr(um, "__cpu_features__", {})
    dispatched = getattr(um, "__cpu_dispatch__", [])
    return [
        f
        for f in dispatched
        if have.get(f) and (f in _NUMPY_ABOVE_AVX2 or f.startswith(_NUMPY_ABOVE_AVX2_PREFIX))
    ]


def mkl_branch() -> str:
    """MKL's code branch in effect in this process ("AUTO", "COMPATIBLE", ...), read from the
    MKL that torch links; "?" where it cannot be read."""
    import torch

    lib = os.path.join(os.path.dirname(torch.__file__), "lib", "libtorch_cpu.so")
    try:
        fn = ctypes.CDLL(lib).mkl_serv_cbwr_get
    except (OSError, AttributeError):
        return "?"
    fn.restype = ctypes.c_int
    fn.argtypes = [ctypes.c_int]
    code = fn(_MKL_CBWR_BRANCH)
    return _MKL_BRANCHES.get(code, str(code))


def in_effect(config: Any) -> str:
    """The realctl.numerics tag of a run: "portable" when the cell asked for it and this process
    runs torch's AVX2 kernels with MKL's COMPATIBLE branch, else "native" with what is in effect
    (e.g. "native (torch AVX512, MKL AUTO)"), so a report can tell runs apart."""
    import torch

    cap = str(torch.backends.cpu.get_cpu_capability())
    branch = mkl_branch()
    if is_portable(config) and cap == "AVX2" and branch == "COMPATIBLE":
        return PORTABLE
    return f"{NATIVE} (torch {cap}, MKL {branch})"
