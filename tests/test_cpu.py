"""The CPU kernels a pocr-bench process computes with: pinned, unless told not to."""

import json
import os
import platform
import subprocess
import sys

import pytest

from pocr_bench.cpu import CHOICE, PINS, numpy_pin

PINNED = "torch AVX2, oneDNN AVX2, MKL AVX2, numpy X86_V3, OpenBLAS Haswell"


@pytest.mark.parametrize(
    "environment, variables, kernels",
    [
        # pinned by pocr-bench itself, before numpy loads and torch picks a kernel
        ({}, ["avx2", "AVX2", "AVX2", numpy_pin(), "Haswell"], PINNED),
        ({"POCR_CPU_ISA": "native"}, [None] * 5, None),  # each library chooses
        # a variable given is kept
        (
            {"ONEDNN_MAX_CPU_ISA": "AVX512_CORE"},
            ["avx2", "AVX512_CORE", "AVX2", numpy_pin(), "Haswell"],
            PINNED.replace("oneDNN AVX2", "oneDNN AVX512_CORE"),
        ),
    ],
)
def test_a_pocr_bench_process_pins_the_cpu_kernels_unless_told_not_to(environment, variables, kernels):
    if platform.machine().lower() not in ("x86_64", "amd64"):
        pytest.skip("the pinned instruction set is x86's; elsewhere nothing is pinned")

    env = {k: v for k, v in os.environ.items() if k not in (CHOICE, *PINS)} | environment
    code = (
        "import json, os, pocr_bench, torch; from pocr_bench.cpu import PINS, cpu_kernels; "
        "torch.ones(4) @ torch.ones(4); "
        "print(json.dumps([[os.environ.get(k) for k in PINS], cpu_kernels()]))"
    )
    found = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert found.returncode == 0, found.stderr
    pinned, named = json.loads(found.stdout)
    assert pinned == variables
    if kernels is not None:
        assert named == kernels
    else:  # numpy and OpenBLAS choose for the CPU they find: at least AVX2's loops
        assert "numpy X86_V3" in named and "OpenBLAS " in named


def test_numpy_loaded_before_the_pin_is_named_as_it_runs():
    """A process that loaded numpy before pocr-bench keeps numpy's own choice: its rows must say
    so rather than claim the pin (numpy is asked, not the variable)."""
    env = {k: v for k, v in os.environ.items() if k not in (CHOICE, *PINS)}
    code = (
        "import numpy; from numpy.lib.introspect import opt_func_info; import pocr_bench; "
        "from pocr_bench.cpu import cpu_kernels; "
        "targets = {t['current'] for f in opt_func_info().values() for t in f.values()}; "
        "print(int('X86_V4' in targets), int('X86_V4' in cpu_kernels()))"
    )
    found = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert found.returncode == 0, found.stderr
    runs_avx512, named_avx512 = found.stdout.split()
    assert runs_avx512 == named_avx512
