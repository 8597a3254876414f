"""The CPU kernels a pocr-bench process computes with: pinned, unless told not to."""

import os
import platform
import subprocess
import sys

import pytest

from pocr_bench.cpu import CHOICE, PINS


@pytest.mark.parametrize(
    "environment, expected",
    [
        ({}, "avx2 AVX2 AVX2 AVX2"),  # pinned by pocr-bench itself, before torch picks a kernel
        ({"POCR_CPU_ISA": "native"}, "None None None"),  # each library chooses
        ({"ONEDNN_MAX_CPU_ISA": "AVX512_CORE"}, "avx2 AVX512_CORE AVX2 AVX2"),  # a variable given is kept
    ],
)
def test_a_pocr_bench_process_pins_the_cpu_kernels_unless_told_not_to(environment, expected):
    if platform.machine().lower() not in ("x86_64", "amd64"):
        pytest.skip("the pinned instruction set is x86's; elsewhere nothing is pinned")

    env = {k: v for k, v in os.environ.items() if k not in (CHOICE, *PINS)} | environment
    code = (
        "import os, pocr_bench, torch; torch.ones(4) @ torch.ones(4); "
        "print(*(os.environ.get(k) for k in ('ATEN_CPU_CAPABILITY', 'ONEDNN_MAX_CPU_ISA', "
        "'MKL_ENABLE_INSTRUCTIONS')), torch.backends.cpu.get_cpu_capability() if "
        "os.environ.get('ATEN_CPU_CAPABILITY') else '')"
    )
    found = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert found.returncode == 0, found.stderr
    assert found.stdout.split() == expected.split()
