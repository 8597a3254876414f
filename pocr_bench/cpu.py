"""The CPU kernels every row is computed with, pinned to one instruction set.

torch (ATen), oneDNN, MKL, numpy's own loops and OpenBLAS each choose their kernels for the CPU
they find, and an AVX-512 machine's sums round differently from an AVX2 machine's: the committed
`default` run's `vima/gt` row came out otherwise on one (success 0.8 against 0.7) and the same
with the first three pinned to AVX2. numpy and OpenBLAS matter as much: unpinned on an AVX-512
machine, the expert's arithmetic rounds otherwise and the demos themselves differ (by
1e-11 m, and by 1e-4 where a contact amplifies it), so `state` on `close_box` trains to another
loss (1.1996e-4 against the committed 1.2460e-4); with them pinned too it gives the committed row
rollout for rollout. So every pocr-bench process pins all five to AVX2, the set the committed rows
were made with, as the package is imported, before numpy loads or any torch operation chooses a
kernel. The libraries' own variables, where set, are left as given; ``POCR_CPU_ISA=native`` lets
each choose. A row names the kernels it was computed with (its ``versions``).
"""

from __future__ import annotations

import os
import platform
from importlib import metadata

# Each library's variable and the value that caps it at AVX2. numpy's is the list of its dispatch
# targets above AVX2, which numpy 2.4 renamed (and it warns of a name it does not dispatch to).
NUMPY_ABOVE_AVX2 = {
    "2.4": "X86_V4 AVX512_ICL AVX512_SPR",
    "2.0": "AVX512F AVX512CD AVX512_KNL AVX512_KNM AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL AVX512_SPR",
}
PINS = {
    "ATEN_CPU_CAPABILITY": "avx2",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
    "MKL_ENABLE_INSTRUCTIONS": "AVX2",
    "NPY_DISABLE_CPU_FEATURES": "",  # by numpy's version: numpy_pin()
    "OPENBLAS_CORETYPE": "Haswell",  # the kernels OpenBLAS picks on an AVX2 AMD EPYC (Zen)
}
CHOICE = "POCR_CPU_ISA"  # "avx2" (the default) or "native"


def numpy_pin() -> str:
    """The value of NPY_DISABLE_CPU_FEATURES that keeps the installed numpy at AVX2, read from its
    version without importing it (the variable counts only before numpy loads)."""
    try:
        major, minor = (int(part) for part in metadata.version("numpy").split(".")[:2])
    except (metadata.PackageNotFoundError, ValueError):
        return NUMPY_ABOVE_AVX2["2.4"]
    return NUMPY_ABOVE_AVX2["2.4" if (major, minor) >= (2, 4) else "2.0"]


def pin_cpu_kernels(environ=os.environ) -> None:
    """Cap the kernels at AVX2 in ``environ`` (this process's, inherited by its workers), on an
    x86-64 CPU, unless ``POCR_CPU_ISA=native``. numpy's pin holds in a process only where numpy
    loads after it (a row says which it ran with: :func:`cpu_kernels` asks numpy itself)."""
    if environ.get(CHOICE, "avx2").lower() == "native":
        return
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return  # the instruction sets named are x86's
    for variable, value in PINS.items():
        environ.setdefault(variable, value or numpy_pin())


def pinned_environment() -> dict[str, str]:
    """The variables that carry the choice to processes started elsewhere (a Ray cluster's)."""
    return {name: os.environ[name] for name in (CHOICE, *PINS) if name in os.environ}


def cpu_kernels() -> str:
    """What this process computes with, for a row's provenance, e.g. "torch AVX2, oneDNN AVX2"."""
    import torch  # noqa: PLC0415 (start-up: the package pins the kernels without loading torch)

    onednn = os.environ.get("ONEDNN_MAX_CPU_ISA", "native")
    mkl = os.environ.get("MKL_ENABLE_INSTRUCTIONS", "native")
    return (
        f"torch {torch.backends.cpu.get_cpu_capability()}, oneDNN {onednn}, MKL {mkl}, "
        f"numpy {_numpy_targets()}, OpenBLAS {_openblas_cores()}"
    )


def _numpy_targets() -> str:
    """The instruction sets numpy's loops run with in this process, as numpy reports them (its
    pin holds only if the variable was set before numpy loaded), e.g. "X86_V3"."""
    from numpy.lib.introspect import opt_func_info  # noqa: PLC0415

    found = {target["current"] for loops in opt_func_info().values() for target in loops.values()}
    return "+".join(sorted(t for t in found if not t.startswith("baseline"))) or "baseline"


def _openblas_cores() -> str:
    """The kernel sets of the OpenBLAS libraries loaded (numpy's and scipy's), as they report them."""
    import scipy.linalg  # noqa: F401, PLC0415 (scipy loads its own OpenBLAS)
    from threadpoolctl import threadpool_info  # noqa: PLC0415

    cores = {i.get("architecture") or "?" for i in threadpool_info() if i.get("internal_api") == "openblas"}
    return "+".join(sorted(cores)) or "none"
