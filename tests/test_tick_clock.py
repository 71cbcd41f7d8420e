"""ivc_clock (firmware_c/node/ivc_clock.h), the node's and the HIL plant's clock: the TSC form stays on
CLOCK_MONOTONIC across its re-anchoring, never steps back, and the automatic choice keeps the system
clock where that is cheap (a native kernel's vDSO)."""
from __future__ import annotations

import time
from pathlib import Path

import pytest

from hil.tick_clock import ClockError, monotonic_clock


def _invariant_tsc() -> bool:
    text = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    return any(line.startswith("flags") and " nonstop_tsc" in line for line in text.splitlines())


def test_tsc_clock_follows_clock_monotonic_across_anchors():
    if not _invariant_tsc():
        with pytest.raises(ClockError, match="invariant time-stamp counter"):
            monotonic_clock("tsc")
        return
    now, source = monotonic_clock("tsc")
    assert source == "tsc"
    worst, last, n = 0.0, 0.0, 0
    end = time.monotonic() + 0.35                 # seven anchor intervals of IVC_CLOCK_ANCHOR_NS
    while (a := time.monotonic()) < end:
        t = now()
        b = time.monotonic()
        assert t >= last, "the clock stepped back"
        last = t
        worst = max(worst, a - t, t - b)          # outside the bracket of two system readings
        n += 1
        if n % 1000 == 0:
            time.sleep(2e-3)                      # let the counter run between reads, too
    assert n > 10000
    assert worst < 50e-6, f"TSC clock {worst * 1e6:.1f} us outside CLOCK_MONOTONIC's bracket"


def test_automatic_choice_keeps_a_cheap_system_clock():
    per_read = 1.0
    for _ in range(5):                            # the least of five batches: a preemption is not the clock
        t0 = time.perf_counter()
        for _ in range(100):
            time.monotonic()
        per_read = min(per_read, (time.perf_counter() - t0) / 100)
    now, source = monotonic_clock("auto")
    assert source == ("system" if per_read < 1e-6 else "tsc"), per_read
    a = time.monotonic()
    assert a - 1e-3 <= now() <= time.monotonic() + 1e-3


def test_unknown_mode_is_refused_by_name():
    with pytest.raises(ClockError, match="'fast'.*auto, system, tsc"):
        monotonic_clock("fast")
