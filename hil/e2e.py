"""End-to-end protection: AUTOSAR E2E Profile 1 style CRC-8 and alive counter, plus the receiver.

Conventions chosen (checked against the Profile 1 definition and an open
implementation of ``E2E_P01Protect``):

* CRC-8 SAE J1850 polynomial 0x1D, not reflected.  Profile 1 chains
  ``Crc_CalculateCRC8`` with start value 0xFF and XORs the result with 0xFF, which
  cancels the J1850 start/final XOR: the effective CRC has **init 0x00 and final
  XOR 0x00** (plain J1850 would be 0xFF/0xFF).
* Data ID mode BOTH: the 16-bit data id is fed first, low byte then high byte; it
  is *not* transmitted (it protects against masquerading: a frame on the wrong id
  fails its CRC).
* The CRC covers every frame byte except the CRC byte itself (CRC at byte 0).
* Alive counter: 4 bits, values 0..14, incremented modulo 15 per transmission
  (0xF is invalid in Profile 1).

Receiver (mirrors ``firmware_c/ivc_e2e.c``; the tests run both on the same
sequences): length check -> CRC -> counter delta against the last *accepted*
counter.  A rejected frame never changes the receiver state, so a burst of
garbage cannot move the expected counter.  The first accepted frame after
init/reset is OK (no history to compare with).  ``max_delta`` is Profile 1's
MaxDeltaCounter: delta 1 is OK, 2..max_delta is OK_SOME_LOST, larger is
WRONG_SEQUENCE; only an explicit reset (the node does it on ENABLE) resyncs.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

COUNTER_MOD = 15


class E2EStatus(IntEnum):
    # Values shared with firmware_c/ivc_e2e.h
    OK = 0
    REPEATED = 1
    WRONG_SEQUENCE = 2
    OK_SOME_LOST = 3
    WRONG_CRC = 4
    MALFORMED_DLC = 5
    UNKNOWN_ID = 6

    @property
    def accepted(self) -> bool:
        return self in (E2EStatus.OK, E2EStatus.OK_SOME_LOST)


def _crc8_table() -> list[int]:
    table = []
    for b in range(256):
        c = b
        for _ in range(8):
            c = ((c << 1) ^ 0x1D) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table.append(c)
    return table


_TABLE = _crc8_table()


def crc8_j1850(data: bytes, init: int = 0x00) -> int:
    """Raw CRC-8 poly 0x1D, no reflection, no final XOR."""
    c = init
    for b in data:
        c = _TABLE[c ^ b]
    return c


def crc8_p01(data_id: int, data_after_crc: bytes) -> int:
    """Profile 1 CRC (data id mode BOTH) over the bytes following the CRC byte."""
    return crc8_j1850(bytes([data_id & 0xFF, (data_id >> 8) & 0xFF]) + bytes(data_after_crc))


def next_counter(c: int) -> int:
    return (c + 1) % COUNTER_MOD


@dataclass
class E2EReceiver:
    """Per-frame-id receiver state."""

    data_id: int
    length: int
    max_delta: int = 2
    last: int = -1  # -1: not synced

    def reset(self) -> None:
        self.last = -1

    def check(self, data: bytes) -> tuple[E2EStatus, int]:
        """Classify one frame. Returns (status, frames lost before it)."""
        if len(data) != self.length:
            return E2EStatus.MALFORMED_DLC, 0
        if crc8_p01(self.data_id, data[1:]) != data[0]:
            return E2EStatus.WRONG_CRC, 0
        ctr = data[1] & 0x0F
        if ctr >= COUNTER_MOD:
            return E2EStatus.WRONG_SEQUENCE, 0
        if self.last < 0:
            self.last = ctr
            return E2EStatus.OK, 0
        delta = (ctr - self.last) % COUNTER_MOD
        if delta == 0:
            return E2EStatus.REPEATED, 0
        if delta > self.max_delta:
            return E2EStatus.WRONG_SEQUENCE, 0
        self.last = ctr
        if delta == 1:
            return E2EStatus.OK, 0
        return E2EStatus.OK_SOME_LOST, delta - 1
