"""What a HIL tick costs where the HIL runs: system calls, the CAN bus, the plant step.

    python benchmarks/bench_hil_tick.py

Runs inside vcan (natively when the kernel has CAN, else inside User-Mode Linux, as ``invctl hil``
does) and prints the cost of each part of the plant's tick path: clock reads and ``select`` (in UML
every system call traps to the host, clock reads included; :mod:`hil.tick_clock` reads the TSC
there, and the row below it is how far its readings fell outside two ``time.monotonic`` ones),
python-can's ``SocketcanBus.send``
against :class:`hil.socketcan_lean.LeanSocketcanBus`, a frame round trip between two processes with
each bus, and the plant's one-tick step (a kernel batch of one, outside OpenMP, and a batch of two,
inside its parallel region). ``invctl hil`` itself reports the
whole loop (hil.json ``real_time_factor``).  In UML the guest is pinned to one host CPU
(:func:`hil.uml.guest_cpu`); ``INVCTL_UML_CPU=off python benchmarks/bench_hil_tick.py`` measures it
unpinned (on the 2-core VM a system call 14.9 us pinned, 51.4 us not).
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

N = 2000


def per_call_us(f, n: int = N) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        f()
    return (time.perf_counter() - t0) / n * 1e6


def round_trip_us(make_bus, n: int = N) -> float:
    """A frame to a forked echo process and its reply back, per round trip [us]."""
    import can
    req = can.Message(arbitration_id=0x100, data=bytes(16), is_extended_id=False, is_fd=True)
    rep = can.Message(arbitration_id=0x200, data=bytes(16), is_extended_id=False, is_fd=True)
    pid = os.fork()
    if pid == 0:
        bus = make_bus([{"can_id": 0x100, "can_mask": 0x7FF}])
        for _ in range(n + 1):
            if bus.recv(1.0) is not None:
                bus.send(rep)
        os._exit(0)
    bus = make_bus([{"can_id": 0x200, "can_mask": 0x7FF}])
    time.sleep(0.5)                      # the echo process binds its socket
    bus.send(req)
    bus.recv(1.0)
    t0 = time.perf_counter()
    for _ in range(n):
        bus.send(req)
        if bus.recv(1.0) is None:
            raise RuntimeError("the echo process did not answer")
    dt = (time.perf_counter() - t0) / n * 1e6
    os.waitpid(pid, 0)
    bus.shutdown()
    return dt


def inside() -> None:
    import can
    import numpy as np
    from codegen.ctrlgen.plant import ZohPlant
    from codegen.design.config import load_preset
    from codegen.model.arm import ArmModel
    from hil.socketcan_lean import LeanSocketcanBus

    print(f"{'clock read (time.monotonic)':44s} {per_call_us(time.monotonic):8.1f} us")
    print(f"{'clock read (time.time)':44s} {per_call_us(time.time):8.1f} us")
    from hil.tick_clock import monotonic_clock
    now, source = monotonic_clock("auto")
    print(f"{'clock read (hil.tick_clock, ' + source + ')':44s} {per_call_us(now):8.1f} us")
    off = []
    for _ in range(200):
        a = time.monotonic()
        t = now()
        b = time.monotonic()
        off.append(max(a - t, t - b, 0.0))
    print(f"{'  outside time.monotonic bracket, worst':44s} {max(off) * 1e6:8.1f} us")
    import select
    import socket
    a, _ = socket.socketpair()
    print(f"{'select, zero timeout':44s} {per_call_us(lambda: select.select([a], [], [], 0)):8.1f} us")
    msg = can.Message(arbitration_id=0x300, data=bytes(16), is_extended_id=False, is_fd=True)
    for name, cls in (("python-can SocketcanBus", can.interfaces.socketcan.SocketcanBus),
                      ("LeanSocketcanBus", LeanSocketcanBus)):
        bus = cls(channel="vcan0", fd=True)
        print(f"{name + '.send':44s} {per_call_us(lambda: bus.send(msg), 500):8.1f} us")
        bus.shutdown()
    for name, cls in (("python-can SocketcanBus", can.interfaces.socketcan.SocketcanBus),
                      ("LeanSocketcanBus", LeanSocketcanBus)):
        us = round_trip_us(lambda f: cls(channel="vcan0", fd=True, can_filters=f))
        print(f"{'round trip between two processes, ' + name:44s} {us:8.1f} us")
    arm = load_preset("neusser2022").arm_params()
    model = ArmModel.get(*arm.n_modes)
    zoh = ZohPlant(model, arm.vector(), 2000.0, 2)
    x, u = np.zeros(2 * model.n), np.zeros(2)
    print(f"{'plant step, one tick (kernel batch of one)':44s} {per_call_us(lambda: zoh.step(x, u)):8.1f} us")
    # a batch of two runs inside the kernel's OpenMP region (a batch of one skips it): the difference
    # to two single steps is what the region costs here
    zoh2 = ZohPlant(model, np.stack([arm.vector()] * 2), 2000.0, 2)
    x2, u2 = np.zeros((2, 2 * model.n)), np.zeros((2, 2))
    print(f"{'plant step, batch of two (OpenMP region)':44s} {per_call_us(lambda: zoh2.step_many(x2, u2)):8.1f} us")


def main() -> None:
    if "--inside" in sys.argv:
        inside()
        return
    from hil.vcan import run_in_vcan
    r = run_in_vcan([sys.executable, str(Path(__file__).resolve()), "--inside"], timeout=600)
    print(f"vcan: {r.path}" + (f", guest pinned to host CPU {r.cpu} (INVCTL_UML_CPU=off: not pinned)"
                                if r.cpu is not None else ""))
    sys.stdout.write(r.stdout)
    if r.returncode != 0 and r.returncode is not None:
        sys.stderr.write(r.stderr[-4000:])
        sys.exit(r.returncode)


if __name__ == "__main__":
    main()
