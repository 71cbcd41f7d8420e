"""Worst-case bus load of a protocol at a control rate, classic CAN and CAN FD (11-bit ids).

Classic CAN, worst-case stuffing (Davis, Burns, Bril, Lukkien 2007): 8n + 47 + floor((34 + 8n - 1) / 4)
bits = 55 + 10n: 44 + 8n frame bits (SOF .. EOF), the 3-bit interframe space, and a stuff bit for
every 4 of the 34 + 8n bits from SOF to the CRC.

CAN FD (ISO 11898-1:2015), split into the two bit rates:
* nominal (arbitration) phase: SOF, 11-bit id, RRS, IDE, FDF, res, BRS = 17 bits with up to
  floor((17 - 1) / 4) dynamic stuff bits, plus CRC delimiter, ACK, ACK delimiter, EOF (7) and
  intermission (3) = 13 bits;
* data phase: ESI + DLC (5 bits) + 8n data bits with up to floor((5 + 8n) / 4) dynamic stuff
  bits (conservative: counted as if the stuffing restarted at BRS), then the stuff count (4 bits),
  the CRC (17 bits for n <= 16, 21 above) and the fixed stuff bits (one before the stuff count,
  then one every 4 bits: 6 for CRC-17, 7 for CRC-21).
"""
from __future__ import annotations

from dataclasses import dataclass

from .protocol import BusProtocol

DEFAULT_LIMIT = 0.80


class BusLoadError(ValueError):
    """Configuration exceeds the bus load limit."""


def classic_frame_bits(n: int) -> int:
    """Worst-case bits of a classic 11-bit-id data frame with n data bytes (incl. 3-bit IFS)."""
    if not 0 <= n <= 8:
        raise ValueError(f"classic CAN frame length {n} not in 0..8")
    return 8 * n + 44 + 3 + (34 + 8 * n - 1) // 4


def fd_frame_bits(n: int) -> tuple[int, int]:
    """Worst-case (nominal-rate bits, data-rate bits) of a CAN FD frame with BRS, n data bytes."""
    nominal = 17 + (17 - 1) // 4 + 13
    crc_bits, fixed_stuff = (17, 6) if n <= 16 else (21, 7)
    data = 5 + 8 * n + (5 + 8 * n) // 4 + 4 + crc_bits + fixed_stuff
    return nominal, data


def frame_time_s(n: int, fd: bool, nominal_bitrate: float, data_bitrate: float | None = None) -> float:
    if not fd:
        return classic_frame_bits(n) / nominal_bitrate
    nom, dat = fd_frame_bits(n)
    return nom / nominal_bitrate + dat / (data_bitrate or nominal_bitrate)


@dataclass(frozen=True)
class BusLoad:
    load: float              # fraction of bus time used
    tick_time_s: float       # bus time per control tick
    rate_hz: float
    frames: dict             # group -> frames per tick
    fd: bool
    nominal_bitrate: float
    data_bitrate: float | None

    def describe(self) -> str:
        kind = (f"CAN FD {self.nominal_bitrate/1e6:g}/{(self.data_bitrate or 0)/1e6:g} Mbit/s" if self.fd
                else f"classic CAN {self.nominal_bitrate/1e6:g} Mbit/s")
        return (f"{kind} at {self.rate_hz:g} Hz: {self.tick_time_s*1e6:.1f} us of bus time per tick, "
                f"load {self.load*100:.1f}%")


def bus_load(proto: BusProtocol, rate_hz: float, nominal_bitrate: float = 1e6,
             data_bitrate: float | None = 5e6, status_every: int = 10) -> BusLoad:
    """Worst-case load: every sensor and command part each tick, status every `status_every` ticks."""
    t = 0.0
    frames: dict[str, float] = {}
    for g in proto.groups:
        if g.name == "control":
            continue  # sporadic, negligible
        per_tick = 1.0 / max(1, status_every) if g.name == "status" else 1.0
        frames[g.name] = per_tick * len(g.parts)
        for p in g.parts:
            t += per_tick * frame_time_s(p.length, proto.fd, nominal_bitrate, data_bitrate)
    return BusLoad(t * rate_hz, t, rate_hz, frames, proto.fd, nominal_bitrate,
                   data_bitrate if proto.fd else None)


def check_bus_load(proto: BusProtocol, rate_hz: float, nominal_bitrate: float = 1e6,
                   data_bitrate: float | None = 5e6, status_every: int = 10,
                   limit: float = DEFAULT_LIMIT) -> BusLoad:
    """Return the load, or raise BusLoadError naming the load and the limit."""
    bl = bus_load(proto, rate_hz, nominal_bitrate, data_bitrate, status_every)
    if bl.load > limit:
        max_rate = rate_hz * limit / bl.load
        raise BusLoadError(f"bus load too high: {bl.describe()} exceeds the {limit*100:.0f}% limit "
                           f"(this layout fits at most {max_rate:.0f} Hz; use CAN FD or a lower rate)")
    return bl
