"""The HIL plant's tick path (hil.flexarm, hil.socketcan_lean): its lean forms give what the shared
definitions give, to the bit, so the HIL plant and verify's closed loop cannot drift apart."""
from __future__ import annotations

import socket

import numpy as np
import pytest

from codegen.ctrlgen.encoders import encoder_lsb, measured_joint_angles_many
from codegen.ctrlgen.plant import ZohPlant
from codegen.model.arm import ArmModel
from hil.flexarm import EncoderModel, FlexArmPlant
from hil.socketcan_lean import LeanSocketcanBus

CTRL_COUNTS = 52428800


def _states(rng: np.random.Generator, n: int, lsb: float) -> np.ndarray:
    """Joint angles spread over the workspace, half of them within 1e-3 counts of a count boundary."""
    x = np.zeros((n, 4))
    x[:, :2] = rng.uniform(-3.0, 3.0, (n, 2))
    if lsb > 0:
        k = np.round(x[:, 0] / lsb)
        x[: n // 2, 0] = (k[: n // 2] + 0.5 + rng.uniform(-1e-3, 1e-3, n // 2)) * lsb
    return x


@pytest.mark.parametrize("plant_counts", [0, 2**14, 2**20 * 50, CTRL_COUNTS])
@pytest.mark.parametrize("seed", [0, 3])
def test_encoder_counts_equal_the_numpy_form_verify_uses(plant_counts, seed):
    rng = np.random.default_rng(seed + plant_counts % 97)
    lsb_p = encoder_lsb(plant_counts) if plant_counts else 0.0
    offset = tuple(rng.uniform(0.0, lsb_p, 2)) if seed and lsb_p else (0.0, 0.0)
    enc = EncoderModel(CTRL_COUNTS, {"encoder_counts_per_rev": plant_counts, "seed": seed}, offset)
    x = _states(rng, 400, lsb_p)
    th = measured_joint_angles_many(x, np.full(len(x), lsb_p), np.tile(offset, (len(x), 1)))
    lsb_c = encoder_lsb(CTRL_COUNTS)
    want = np.clip(np.floor(th / lsb_c + 0.5), -2**31, 2**31 - 1).astype(np.int64)   # verify_robust's form
    got = np.array([enc.counts(xi) for xi in x], dtype=np.int64)
    assert np.array_equal(got, want)
    assert np.array_equal(np.array([enc.th(xi) for xi in x]), th)


@pytest.mark.parametrize("delay", [0, 2])
def test_plant_steps_equal_the_batched_zoh_plant(delay):
    model = ArmModel.get(3, 3)
    from codegen.design.config import load_preset
    params = load_preset("neusser2022").arm_params().vector()
    rng = np.random.default_rng(delay)
    x0 = np.zeros(2 * model.n)
    x0[:2] = (-0.8, 0.7)
    plant = FlexArmPlant((3, 3), params, x0, 2000.0, 2, delay_ticks=delay)
    zoh = ZohPlant(model, params[None, :], 2000.0, 2)
    u = rng.uniform(-2.0, 2.0, (60, 2))
    x = x0[None, :].copy()
    for k in range(60):
        plant.step(list(u[k]), 1 / 2000.0)
        x, ok = zoh.step_many(x, u[max(k - delay, 0)][None, :])
        assert ok.all()
    xs, us = plant.trajectory()
    assert np.array_equal(xs[-1], x[0])
    assert np.array_equal(us[delay:], u[: 60 - delay])
    assert np.array_equal(us[:delay], np.repeat(u[:1], delay, axis=0))
    with pytest.raises(ValueError, match="batch of one"):
        ZohPlant(model, np.stack([params, params]), 2000.0, 2).step(x0, np.zeros(2))


class _Sock:
    def __init__(self) -> None:
        self.timeouts: list[tuple[int, int]] = []

    def setsockopt(self, level, opt, value) -> None:
        assert (level, opt) == (socket.SOL_SOCKET, socket.SO_RCVTIMEO)
        self.timeouts.append(tuple(np.frombuffer(value, dtype=np.int64)))


def test_receive_timeout_is_set_again_only_outside_its_window():
    """A reused SO_RCVTIMEO may exceed the asked timeout by 5 % + 10 us, never fall short of it."""
    bus = LeanSocketcanBus.__new__(LeanSocketcanBus)
    bus.socket, bus._rcvtimeo = _Sock(), None
    bus._set_timeout(0.5)
    bus._set_timeout(0.4999)          # within the window: no system call
    bus._set_timeout(0.48)
    assert bus.socket.timeouts == [(0, 500000)]
    bus._set_timeout(0.47)            # 0.5 > 0.47 * 1.05 + 10 us: set again
    bus._set_timeout(0.6)             # longer than the one in force: set again
    bus._set_timeout(0.0000001)       # rounds to 1 us, never to 0 (which would block forever)
    bus._set_timeout(None)
    bus._set_timeout(None)
    assert bus.socket.timeouts == [(0, 500000), (0, 470000), (0, 600000), (0, 1), (0, 0)]


def test_short_timeouts_wait_in_select_not_in_a_jiffy_rounded_receive_timeout(monkeypatch):
    """SO_RCVTIMEO has jiffy resolution: a real-time wait of a fraction of a tick must not use it."""
    import hil.socketcan_lean as lean
    calls: list[float] = []
    monkeypatch.setattr(lean.select, "select", lambda r, w, x, t: calls.append(t) or ([], [], []))
    bus = LeanSocketcanBus.__new__(LeanSocketcanBus)
    bus.socket, bus._rcvtimeo, bus._filters, bus._is_filtered = _Sock(), None, None, False
    assert bus.recv(300e-6) is None
    assert calls == [300e-6] and bus.socket.timeouts == []


def _timestamped_pair() -> tuple[socket.socket, socket.socket]:
    from can.interfaces.socketcan import constants
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    b.setsockopt(socket.SOL_SOCKET, constants.SO_TIMESTAMPNS, 1)   # as python-can sets on its CAN socket
    return a, b


@pytest.mark.parametrize("size", [16, 72])
def test_receive_without_address_gives_what_socket_recvmsg_gives(size):
    """RecvNoAddress (libc recvmsg, msg_name NULL: no ioctl(SIOCGIFNAME) per CAN frame) returns the
    bytes, the kernel's receive timestamp and the flags that socket.recvmsg returns for the same frame."""
    import time

    from hil.socketcan_lean import _ANC, _TIMESPEC, RecvNoAddress
    a, b = _timestamped_pair()
    a2, b2 = _timestamped_pair()
    raw = RecvNoAddress(b.fileno(), 72, _ANC)
    assert raw(socket.MSG_DONTWAIT) is None                       # empty queue: would block
    rng = np.random.default_rng(size)
    for _ in range(20):
        frame = rng.integers(0, 256, size, dtype=np.uint8).tobytes()
        t0 = time.time()
        a.send(frame)
        a2.send(frame)
        data, anc, flags = raw(0)
        sec, ns = _TIMESPEC.unpack(anc[0][2])
        assert t0 - 1e-3 <= sec + ns * 1e-9 <= time.time() + 1e-3      # the kernel's CLOCK_REALTIME stamp
        ref_data, ref_anc, ref_flags, _ = b2.recvmsg(72, _ANC, 0)
        assert data == ref_data == frame and flags == ref_flags
        assert [(lv, kd) for lv, kd, _ in anc] == [(lv, kd) for lv, kd, _ in ref_anc] != []
        assert all(len(d) == len(r[2]) == 16 for (_, _, d), r in zip(anc, ref_anc))   # struct timespec
    a.send(bytes(100))                                            # longer than the buffer: truncated
    data, _, flags = raw(0)
    assert data == bytes(72) and flags & socket.MSG_TRUNC
    b.close()
    with pytest.raises(OSError):                                  # EBADF is an error, not "no frame"
        raw(socket.MSG_DONTWAIT)
    for s in (a, a2, b2):
        s.close()
