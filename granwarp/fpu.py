"""Flush subnormal floats to zero on the CPU thread that launches the kernels.

Warp's ``cpu`` device runs kernels in the calling thread. In a bed at rest or under slow loading,
products of small quantities (rotation vectors, angular momenta, squared velocity components) fall
below 1.2e-38, the float32 normal range, and x86 CPUs handle each such subnormal operand with a
microcode assist about a hundred times slower than a normal operation: in a crush12 bed after 200
steps the integration kernel took 32 ms instead of 2.3 ms and the beam kernel 38 ms instead of
5.8 ms. Subnormals carry no physics here (in SI units every meaningful value of this code is far
above 1e-30), so :func:`flush_subnormals` sets the SSE control register's flush-to-zero (FTZ) and
denormals-are-zero (DAZ) bits, as GPUs do for float32 under fast math.

It affects floating-point arithmetic of the calling thread only (numpy included) and is a no-op
where it cannot be done (not x86-64, no glibc fenv).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import platform

#: MXCSR bits: flush-to-zero (15) and denormals-are-zero (6)
_FTZ_DAZ = 0x8040
#: glibc x86-64 ``fenv_t``: 28 bytes of x87 environment, then the 32-bit MXCSR
_FENV_SIZE, _MXCSR_OFFSET = 32, 28


def _libm():
    if platform.machine().lower() not in ("x86_64", "amd64") or platform.system() != "Linux":
        return None
    name = ctypes.util.find_library("m")
    if name is None:
        return None
    try:
        return ctypes.CDLL(name)
    except OSError:
        return None


def _mxcsr(libm):
    env = (ctypes.c_ubyte * _FENV_SIZE)()
    if libm.fegetenv(env) != 0:
        return None, env
    return int.from_bytes(bytes(env[_MXCSR_OFFSET : _MXCSR_OFFSET + 4]), "little"), env


def flush_subnormals(enable: bool = True) -> bool:
    """Set (or clear) FTZ and DAZ for the calling thread. Returns True when the bits are now as
    asked, False where this platform offers no way to set them."""
    libm = _libm()
    if libm is None:
        return False
    mxcsr, env = _mxcsr(libm)
    if mxcsr is None:
        return False
    mxcsr = (mxcsr | _FTZ_DAZ) if enable else (mxcsr & ~_FTZ_DAZ)
    env[_MXCSR_OFFSET : _MXCSR_OFFSET + 4] = (ctypes.c_ubyte * 4)(*mxcsr.to_bytes(4, "little"))
    if libm.fesetenv(env) != 0:
        return False
    return subnormals_flushed() == enable


def subnormals_flushed() -> bool:
    """Whether FTZ and DAZ are both set for the calling thread (False where they cannot be read)."""
    libm = _libm()
    if libm is None:
        return False
    mxcsr, _ = _mxcsr(libm)
    return mxcsr is not None and (mxcsr & _FTZ_DAZ) == _FTZ_DAZ
