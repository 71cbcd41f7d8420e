"""The plant's clock on the HIL tick path: the node's own ``ivc_clock`` (firmware_c/node) through cffi.

Inside User-Mode Linux ``time.monotonic()`` is a system call trapped to the host (about 50 us, one of
the few system calls of a lock-step tick); ``ivc_clock`` reads the invariant TSC there instead, fitted
against CLOCK_MONOTONIC (see ``ivc_clock.h``), and CLOCK_MONOTONIC itself where that is cheap (a native
kernel's vDSO).  Its readings are CLOCK_MONOTONIC seconds, within the bracket of one anchor reading
(``benchmarks/bench_hil_tick.py`` prints the offset), so they mix with ``time.monotonic()``.
"""
from __future__ import annotations

from typing import Callable

from codegen.common.cbuild import compile_module, load_module
from codegen.common.resources import firmware_dir

CDEF = """
typedef enum { IVC_CLOCK_AUTO = 0, IVC_CLOCK_SYSTEM = 1, IVC_CLOCK_TSC = 2 } ivc_clock_mode_t;
int ivc_clock_init(ivc_clock_mode_t mode, char *err, size_t errlen);
uint64_t ivc_clock_now_ns(void);
uint64_t ivc_clock_now_us(void);
const char *ivc_clock_source(void);
uint32_t ivc_clock_system_cost_ns(void);
"""
MODES = {"auto": 0, "system": 1, "tsc": 2}


class ClockError(RuntimeError):
    pass


def build():
    """The compiled module (cached by the hash of its sources)."""
    fw = firmware_dir("node")
    return compile_module([fw / "ivc_clock.h", fw / "ivc_clock_linux.c"], CDEF,
                          extra_cflags=["-D_POSIX_C_SOURCE=200809L"], stem="_ivc_clock")


def monotonic_clock(mode: str = "auto") -> tuple[Callable[[], float], str]:
    """``(now, source)``: a function giving CLOCK_MONOTONIC seconds, and "system" or "tsc".  One clock
    per process (``ivc_clock`` keeps its fit in static state)."""
    if mode not in MODES:
        raise ClockError(f"clock mode {mode!r}: must be one of {', '.join(MODES)}")
    ffi, lib = load_module(build())
    err = ffi.new("char[256]")
    if lib.ivc_clock_init(MODES[mode], err, 256) != 0:
        raise ClockError(ffi.string(err).decode())
    now_ns = lib.ivc_clock_now_ns

    def now() -> float:
        return now_ns() * 1e-9

    return now, ffi.string(lib.ivc_clock_source()).decode()
