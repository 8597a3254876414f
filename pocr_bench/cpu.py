"""The CPU kernels every row is computed with, pinned to one instruction set.

torch (ATen), oneDNN and MKL each choose their kernels for the CPU they find, and an AVX-512
machine's sums round differently from an AVX2 machine's: the committed `default` run's `vima/gt`
row came out otherwise on one (success 0.8 against 0.7) and the same with these three pinned to
AVX2. So every pocr-bench process pins them to AVX2, the set the committed rows were made with,
as the package is imported, before any torch operation chooses a kernel. The libraries' own
variables, where set, are left as given; ``POCR_CPU_ISA=native`` lets each choose. A row names
the kernels it was computed with (its ``versions``).
"""

from __future__ import annotations

import os
import platform

# Each library's variable and the value that caps it at AVX2.
PINS = {"ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2", "MKL_ENABLE_INSTRUCTIONS": "AVX2"}
CHOICE = "POCR_CPU_ISA"  # "avx2" (the default) or "native"


def pin_cpu_kernels(environ=os.environ) -> None:
    """Cap the kernels at AVX2 in ``environ`` (this process's, inherited by its workers), on an
    x86-64 CPU, unless ``POCR_CPU_ISA=native``."""
    if environ.get(CHOICE, "avx2").lower() == "native":
        return
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return  # the instruction sets named are x86's
    for variable, value in PINS.items():
        environ.setdefault(variable, value)


def pinned_environment() -> dict[str, str]:
    """The variables that carry the choice to processes started elsewhere (a Ray cluster's)."""
    return {name: os.environ[name] for name in (CHOICE, *PINS) if name in os.environ}


def cpu_kernels() -> str:
    """What this process computes with, for a row's provenance, e.g. "torch AVX2, oneDNN AVX2"."""
    import torch  # noqa: PLC0415 (start-up: the package pins the kernels without loading torch)

    onednn = os.environ.get("ONEDNN_MAX_CPU_ISA", "native")
    mkl = os.environ.get("MKL_ENABLE_INSTRUCTIONS", "native")
    return f"torch {torch.backends.cpu.get_cpu_capability()}, oneDNN {onednn}, MKL {mkl}"
