"""End-to-end protection: AUTOSAR E2E Profile 1 (CRC-8) and Profile 5 (CRC-16), plus the receiver.

Which profile a frame uses is decided by :mod:`hil.protocol` and carried by every
:class:`hil.protocol.Part`: Profile 5 on CAN FD (every frame, so none above 30 bytes carries a
CRC-8), Profile 1 on classic CAN (8-byte frames, where the 3-byte Profile 5 header would not
leave room for the sensor group).  Measured (tests/test_hil_e2e.py): the Profile 5 CRC-16 has
Hamming distance >= 4 on every frame length used; the Profile 1 CRC-8 has Hamming distance 3
on every frame longer than 2 bytes (0x11D is a primitive polynomial without the (x+1) factor,
so some 3-bit errors always pass: 198 of the 41,664 in an 8-byte frame).  On classic CAN the
bus's own CRC-15 (HD 6) covers transmission errors; the E2E CRC-8 is the weaker, end-to-end
layer there.

Profile 1:

* CRC-8 SAE J1850 polynomial 0x1D, not reflected.  Profile 1 chains
  ``Crc_CalculateCRC8`` with start value 0xFF and XORs the result with 0xFF, which
  cancels the J1850 start/final XOR: the effective CRC has **init 0x00 and final
  XOR 0x00** (plain J1850 would be 0xFF/0xFF).
* Data ID mode BOTH: the 16-bit data id is fed first, low byte then high byte; it
  is *not* transmitted (a frame on the wrong id fails its CRC).
* CRC at byte 0, covering every frame byte after it.  Alive counter in byte 1 bits
  0..3, values 0..14, modulo 15 (0xF is invalid).  Byte 1 bits 4..7 carry the group
  sequence extension (see below).

Profile 5:

* CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, not reflected, no final XOR) over the
  frame bytes after the CRC (from the counter on), then the data id low byte, high byte.
* CRC little endian in bytes 0..1, 8-bit counter (0..255, modulo 256) in byte 2.

Group sequence: every part of a group sent for one tick carries the group's sequence
number, so a receiver can tell the parts of one tick from stale parts of an earlier one.
Profile 5: the 8-bit counter itself (modulo 256).  Profile 1: counter + 15 * (byte 1 bits
4..7), modulo 240.  Both periods exceed the node's largest watchdog span in ticks.

Receiver (mirrors ``firmware_c/node/ivc_e2e.c``; the tests run both on the same sequences), the
check status of AUTOSAR E2E Profiles 1/5:

* NO_NEW_DATA: no frame (``check(None)``); state unchanged.
* MALFORMED_DLC / WRONG_CRC: state unchanged (a burst of garbage cannot move the counter).
* INITIAL: the first valid frame after init/reset; it only synchronises the counter, its data
  is not used (a replayed frame must not be accepted because it came first).
* REPEATED: same counter as the last valid frame; state unchanged.
* OK (delta 1) / OK_SOME_LOST (delta 2..max_delta, ``lost = delta - 1``): data usable.
* WRONG_SEQUENCE: delta > max_delta.  The receiver adopts the new counter and starts
  SyncCounter: the next ``sync_init`` in-sequence frames are SYNC (data not used), after which
  frames are OK again.  So a burst of loss costs ``1 + sync_init`` frames, not a counter wrap.
"""
from __future__ import annotations

import binascii

from dataclasses import dataclass
from enum import IntEnum

P01, P05 = 1, 5
P01_MAX_LEN = 8          # Profile 1 only on classic CAN frames (AUTOSAR allows up to 30 bytes)
P01_HEADER, P05_HEADER = 2, 3
COUNTER_MOD = {P01: 15, P05: 256}
SEQ_MOD = {P01: 240, P05: 256}
SYNC_INIT = 1            # in-sequence frames needed after WRONG_SEQUENCE before data is used


class E2EStatus(IntEnum):
    # Values shared with firmware_c/node/ivc_e2e.h
    OK = 0
    REPEATED = 1
    WRONG_SEQUENCE = 2
    OK_SOME_LOST = 3
    WRONG_CRC = 4
    MALFORMED_DLC = 5
    UNKNOWN_ID = 6
    INITIAL = 7
    SYNC = 8
    NO_NEW_DATA = 9

    @property
    def accepted(self) -> bool:
        """Data of the frame may be used."""
        return self in (E2EStatus.OK, E2EStatus.OK_SOME_LOST)


def header_bytes(profile: int) -> int:
    return P01_HEADER if profile == P01 else P05_HEADER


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


def crc16_ccitt_false(data: bytes, init: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, not reflected, no final XOR.  The standard library's
    ``binascii.crc_hqx`` is exactly this CRC with ``init`` as its start value, in C (every frame of
    the HIL's tick path is checked or sealed with it)."""
    return binascii.crc_hqx(bytes(data), init)


def crc8_p01(data_id: int, data_after_crc: bytes) -> int:
    """Profile 1 CRC (data id mode BOTH) over the bytes following the CRC byte."""
    return crc8_j1850(bytes([data_id & 0xFF, (data_id >> 8) & 0xFF]) + bytes(data_after_crc))


def crc16_p05(data_id: int, data_after_crc: bytes) -> int:
    """Profile 5 CRC over the bytes following the two CRC bytes, then the data id (low, high)."""
    return crc16_ccitt_false(bytes(data_after_crc) + bytes([data_id & 0xFF, (data_id >> 8) & 0xFF]))


def counter_of(profile: int, data: bytes) -> int:
    return data[1] & 0x0F if profile == P01 else data[2]


def seq_of(profile: int, data: bytes) -> int:
    """Group sequence number of a frame (see module docstring)."""
    return (data[1] & 0x0F) + 15 * (data[1] >> 4) if profile == P01 else data[2]


def protect(profile: int, data_id: int, buf: bytearray, seq: int) -> None:
    """Write the header for group sequence `seq` (counter derived from it) and the CRC, in place."""
    seq %= SEQ_MOD[profile]
    if profile == P01:
        buf[1] = (seq % 15) | ((seq // 15) << 4)
        buf[0] = crc8_p01(data_id, bytes(buf[1:]))
    else:
        buf[2] = seq
        c = crc16_p05(data_id, bytes(buf[2:]))
        buf[0], buf[1] = c & 0xFF, c >> 8


def crc_ok(profile: int, data_id: int, data: bytes) -> bool:
    if profile == P01:
        return crc8_p01(data_id, data[1:]) == data[0]
    return crc16_p05(data_id, data[2:]) == data[0] | (data[1] << 8)


def next_seq(profile: int, seq: int) -> int:
    return (seq + 1) % SEQ_MOD[profile]


@dataclass
class E2EReceiver:
    """Per-frame-id receiver state (see the module docstring for the statuses)."""

    data_id: int
    length: int
    max_delta: int = 2
    profile: int = P01
    sync_init: int = SYNC_INIT
    last: int = -1      # last valid counter, -1: waiting for the first frame
    sync: int = 0       # SyncCounter: in-sequence frames still needed after WRONG_SEQUENCE

    def reset(self) -> None:
        self.last = -1
        self.sync = 0

    def check(self, data: bytes | None) -> tuple[E2EStatus, int]:
        """Classify one frame (None: no new data). Returns (status, frames lost before it)."""
        if data is None:
            return E2EStatus.NO_NEW_DATA, 0
        hdr = header_bytes(self.profile)
        if len(data) != self.length or len(data) < hdr:
            return E2EStatus.MALFORMED_DLC, 0
        if not crc_ok(self.profile, self.data_id, data):
            return E2EStatus.WRONG_CRC, 0
        ctr = counter_of(self.profile, data)
        mod = COUNTER_MOD[self.profile]
        if ctr >= mod:
            return E2EStatus.WRONG_SEQUENCE, 0  # invalid value (P01 0xF): never adopted
        if self.last < 0:
            self.last = ctr
            return E2EStatus.INITIAL, 0
        delta = (ctr - self.last) % mod
        if delta == 0:
            return E2EStatus.REPEATED, 0
        self.last = ctr
        if delta > self.max_delta:
            self.sync = self.sync_init
            return E2EStatus.WRONG_SEQUENCE, 0
        if self.sync > 0:
            self.sync -= 1
            return E2EStatus.SYNC, 0
        if delta == 1:
            return E2EStatus.OK, 0
        return E2EStatus.OK_SOME_LOST, delta - 1
