"""Subnormal floats are flushed to zero on the CPU thread that runs the kernels."""

import platform

import numpy as np
import pytest

from granwarp.fpu import flush_subnormals, subnormals_flushed

X86_LINUX = platform.machine().lower() in ("x86_64", "amd64") and platform.system() == "Linux"


@pytest.mark.skipif(not X86_LINUX, reason="FTZ/DAZ are set through glibc's x86-64 fenv")
def test_flush_subnormals_zeroes_subnormal_results_and_restores():
    """Set FTZ/DAZ and check that a product below the float32 normal range becomes zero, then clear
    them and check that gradual underflow is back."""
    was = subnormals_flushed()
    tiny = np.float32(1e-37)  # normal (the smallest normal float32 is 1.18e-38)
    try:
        assert flush_subnormals(True) and subnormals_flushed()
        assert tiny * np.float32(1e-3) == 0.0  # 1e-40 is subnormal: flushed
        assert flush_subnormals(False) and not subnormals_flushed()
        assert tiny * np.float32(1e-3) > 0.0  # 1e-40, a subnormal
    finally:
        flush_subnormals(was)


def test_simulation_on_cpu_flushes_subnormals(tmp_path):
    """Build a CPU simulation and check that it left FTZ/DAZ on for this thread (where possible)."""
    import granwarp as gw

    flush_subnormals(False)
    cfg = gw.config.validate({"simulation": {"duration": 1e-6}, "grains": {"mesh_size": 0.02, "centers": [[0, 0, 0.05]]}})
    gw.Simulation(cfg)
    assert subnormals_flushed() == X86_LINUX
