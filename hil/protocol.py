"""Bus protocol between the plant simulator and the controller node: the single source of truth.

Everything else is derived from the :class:`BusProtocol` built here:

* the DBC (``hil.dbc.build_database`` -> cantools ``Database`` -> ``dump_file``),
* the C pack/unpack code (``hil.codegen_bus`` renders ``templates/ivc_bus.{h,c}.j2``),
* the Python packer/unpacker used by the harness (:func:`pack_group`, :func:`unpack_part`).

Layout rules (identical for classic CAN and CAN FD, only the payload budget differs):

* A logical *message group* (sensor, command, control, status) is split into one or
  more *parts*; each part is one CAN frame with its own 11-bit id and E2E data id.
* Every part starts with an E2E header (:mod:`hil.e2e`): on CAN FD AUTOSAR Profile 5
  (CRC-16 in bytes 0..1, 8-bit counter in byte 2; 3 bytes), on classic CAN Profile 1
  (CRC-8 in byte 0, 4-bit counter and a 4-bit sequence extension in byte 1; 2 bytes).  Payload signals follow the header, byte
  aligned, little endian, greedily filled in declaration order.
* All parts of one group sent for the same tick carry the same group sequence number
  (Profile 5: the counter; Profile 1: counter + 15 * extension, period 240), which is how a
  receiver knows the parts belong together and rejects a stale part of an earlier tick
  (a group is complete when its last part arrives and every part accepted since carries
  that sequence number).
* Fixed-point signals carry two power-of-two scales: ``shift`` (bus: value =
  raw_bus * 2**-shift) and ``ctrl_shift`` (the controller's raw int format).
  The generated C converts between them with a shift and saturation, so the
  bus can use int24 on classic CAN while the controller keeps its int32 formats.

Why a generator of our own instead of ``cantools generate_c_source``: the E2E
CRC/counter handling, the multi-part grouping and the bus<->controller fixed-point
rescaling into the controller's own structs (``ivc_sensors_t``/``ivc_command_t``)
are not expressible in cantools' generated code, which only maps one frame to a
struct of physical/raw values.  cantools stays the independent cross-check: the
DBC it writes is used by the tests to decode every logged frame.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Mapping, Sequence

from . import e2e

from codegen.ctrlgen.manifest import coordinate_names

FD_LENGTHS: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)

# Control commands (control group, signal "cmd").
CMD_NONE, CMD_START, CMD_STOP, CMD_ENABLE, CMD_FAULT_RESET = 0, 1, 2, 3, 4
CONTROL_COMMANDS: dict[str, int] = {
    "start": CMD_START, "stop": CMD_STOP, "enable": CMD_ENABLE, "fault_reset": CMD_FAULT_RESET,
}
STATES: dict[int, str] = {0: "IDLE", 1: "MOVE", 2: "HOLD", 3: "FAULT"}
FAULT_REASONS: dict[int, str] = {0: "NONE", 1: "WATCHDOG", 2: "BAD_INPUT", 3: "COMMAND", 4: "SATURATION",
                                 5: "TORQUE_LIMIT", 6: "TORQUE_RATE", 7: "IMPLAUSIBLE"}

# Status counters reported by the node (status group), in this order.
STATUS_COUNTERS: tuple[str, ...] = (
    "rx_ok", "rx_some_lost", "rx_lost_frames", "rej_crc", "rej_sequence", "rej_repeated",
    "rej_dlc", "rej_unknown_id", "wd_trips", "incomplete", "rx_sync",
)


@dataclass(frozen=True)
class Signal:
    """One payload signal. ``c_field`` is the C lvalue path inside the group's C struct."""

    name: str
    bits: int
    signed: bool
    c_field: str
    shift: int = 0                 # bus scaling: value = raw_bus * 2**-shift
    ctrl_shift: int | None = None  # controller raw scaling; None: copied unchanged
    unit: str = ""

    @property
    def nbytes(self) -> int:
        return self.bits // 8

    @property
    def raw_min(self) -> int:
        return -(1 << (self.bits - 1)) if self.signed else 0

    @property
    def raw_max(self) -> int:
        return (1 << (self.bits - 1)) - 1 if self.signed else (1 << self.bits) - 1


@dataclass(frozen=True)
class PlacedSignal:
    signal: Signal
    offset: int  # byte offset in the frame


@dataclass(frozen=True)
class Part:
    """One CAN frame of a group."""

    name: str
    group: str
    index: int
    can_id: int
    data_id: int
    length: int              # frame length in bytes (a valid DLC length)
    signals: tuple[PlacedSignal, ...]
    is_last: bool
    profile: int = e2e.P01   # AUTOSAR E2E profile of the header (hil.e2e.P01 / P05)


@dataclass(frozen=True)
class Group:
    name: str
    direction: str           # "to_node" or "from_node"
    c_type: str              # C struct the signals live in
    parts: tuple[Part, ...]

    @property
    def profile(self) -> int:
        return self.parts[0].profile

    @property
    def signals(self) -> list[Signal]:
        return [ps.signal for p in self.parts for ps in p.signals]


@dataclass(frozen=True)
class BusProtocol:
    fd: bool
    groups: tuple[Group, ...]
    sensor_bits: int
    torque_shift: int
    q_shifts: tuple[int, ...]
    qd_shifts: tuple[int, ...]
    max_payload: int = field(default=64)
    structure: str = "exact"   # sensor frame: "exact" (q, qd) or "robust" (joint encoder counts)
    n_modes: tuple[int, int] = (3, 3)   # exact: the modal coordinates the sensor frame carries

    @property
    def coord_names(self) -> tuple[str, ...]:
        return coordinate_names(self.n_modes)

    def group(self, name: str) -> Group:
        for g in self.groups:
            if g.name == name:
                return g
        raise KeyError(f"no group {name!r}; groups: {[g.name for g in self.groups]}")

    @property
    def parts(self) -> list[Part]:
        return [p for g in self.groups for p in g.parts]

    def part_by_id(self, can_id: int) -> Part | None:
        for p in self.parts:
            if p.can_id == can_id:
                return p
        return None

    def frames_per_tick(self, status_every: int) -> dict[str, float]:
        """Frames of each group per control tick (status is periodic)."""
        return {"sensor": len(self.group("sensor").parts), "command": len(self.group("command").parts),
                "status": len(self.group("status").parts) / max(1, status_every)}


def valid_length(n: int, fd: bool) -> int:
    """Smallest valid frame length >= n for the bus kind (FD has a sparse DLC table)."""
    if not fd:
        if n > 8:
            raise ValueError(f"{n} bytes do not fit a classic CAN frame (max 8)")
        return n
    for L in FD_LENGTHS:
        if L >= n:
            return L
    raise ValueError(f"{n} bytes do not fit a CAN FD frame (max 64)")


def _chunks(group: str, signals: Sequence[Signal], budget: int) -> list[list[Signal]]:
    chunks: list[list[Signal]] = [[]]
    used = 0
    for s in signals:
        if s.nbytes > budget:
            raise ValueError(f"signal {s.name} ({s.bits} bits) does not fit any frame")
        if used + s.nbytes > budget:
            chunks.append([])
            used = 0
        chunks[-1].append(s)
        used += s.nbytes
    if len(chunks) > 16:
        raise ValueError(f"group {group} needs {len(chunks)} frames; the part index has 4 bits")
    return chunks


def _split(group: str, direction: str, c_type: str, signals: Sequence[Signal], base_id: int,
           data_id_base: int, fd: bool) -> Group:
    """Greedy split of signals into parts of at most the bus's payload budget.

    E2E profile: 5 (CRC-16) on CAN FD, 1 (CRC-8) on classic CAN (see hil/e2e.py for why).
    """
    frame = 64 if fd else 8
    profile = e2e.P05 if fd else e2e.P01
    chunks = _chunks(group, signals, frame - e2e.header_bytes(profile))
    parts = []
    for i, chunk in enumerate(chunks):
        off = e2e.header_bytes(profile)
        placed = []
        for s in chunk:
            placed.append(PlacedSignal(s, off))
            off += s.nbytes
        name = group if len(chunks) == 1 else f"{group}_p{i}"
        parts.append(Part(name=name, group=group, index=i, can_id=base_id + i, data_id=data_id_base + i,
                          length=valid_length(off, fd), signals=tuple(placed), is_last=i == len(chunks) - 1,
                          profile=profile))
    return Group(group, direction, c_type, tuple(parts))


def encoder_signals(n_joints: int) -> list[Signal]:
    """Sensor group of the robust structure: tick + one int32 count per joint encoder.

    Counts always ride at full int32 width (no bus scaling): dropping LSBs would change the
    encoder resolution the controller was designed for, which is a plant property (--plant).
    """
    if not 1 <= n_joints <= 8:
        raise ValueError(f"n_joints must be in 1..8, got {n_joints}")
    return [Signal("tick", 32, False, "tick")] + [Signal(f"enc_{i}", 32, True, f"enc[{i}]", 0, None, "count")
                                                  for i in range(n_joints)]


def build_protocol(*, fd: bool = True, sensor_bits: int | None = None,
                   q_shifts: Sequence[int] | None = None, qd_shifts: Sequence[int] | None = None,
                   torque_shift: int = 16, base_id: int = 0x100, encoders: int | None = None,
                   n_modes: tuple[int, int] = (3, 3)) -> BusProtocol:
    """Describe every frame.

    ``encoders``: None for the exact structure's sensor group (all 16 states); a joint count
    for the robust structure's (tick + encoder counts, see :func:`encoder_signals`; the q/qd
    shifts are then unused).  Callers take it, the mode counts and the shifts from the
    controller's manifest (:func:`codegen.ctrlgen.manifest.load_manifest`), never assume them.

    ``q_shifts``/``qd_shifts``/``torque_shift`` are the *controller's* raw formats
    (``IVC_SENSOR_Q_SHIFT_Q`` etc.).  With int32 bus signals the bus uses the same
    shifts (no rescaling); with int24 signals the bus shift is 8 lower, keeping the
    controller's range and dropping 8 LSBs.  Default signal width: int24 on both
    buses, which lets the whole sensor state ride in one 64-byte FD frame.
    """
    names = coordinate_names(n_modes)
    nx = len(names)
    q_shifts = tuple(q_shifts if q_shifts else [24] * nx)     # robust: unused, kept for the record
    qd_shifts = tuple(qd_shifts if qd_shifts else [20] * nx)
    if encoders is None and (len(q_shifts) != nx or len(qd_shifts) != nx):
        raise ValueError(f"need {nx} q and qd shifts for {n_modes[0]}+{n_modes[1]} modes "
                         f"(got {len(q_shifts)} and {len(qd_shifts)})")
    bits = sensor_bits if sensor_bits is not None else 24
    if bits not in (24, 32):
        raise ValueError("sensor_bits must be 24 or 32")
    drop = 32 - bits

    if encoders is not None:
        sensor = encoder_signals(encoders)
    else:
        sensor = [Signal("tick", 32, False, "tick")]
        sensor += [Signal(f"q_{n}", bits, True, f"q[{i}]", q_shifts[i] - drop, q_shifts[i],
                          "rad" if i < 2 else "m") for i, n in enumerate(names)]
        sensor += [Signal(f"qd_{n}", bits, True, f"qd[{i}]", qd_shifts[i] - drop, qd_shifts[i],
                          "rad/s" if i < 2 else "m/s") for i, n in enumerate(names)]
    command = [Signal("tick", 32, False, "tick"),
               Signal("state", 8, False, "cmd.state"), Signal("fault_reason", 8, False, "cmd.fault_reason")]
    command += [Signal(f"u{i}", bits, True, f"cmd.u[{i}]", torque_shift - drop, torque_shift, "N.m")
                for i in range(2)]
    control = [Signal("cmd", 8, False, "cmd"), Signal("arg", 8, False, "arg")]
    status = [Signal("state", 8, False, "state"), Signal("fault_reason", 8, False, "fault_reason"),
              Signal("tick", 32, False, "tick")]
    status += [Signal(n, 16, False, n) for n in STATUS_COUNTERS]

    groups = (
        _split("sensor", "to_node", "ivc_sensors_t", sensor, base_id + 0x00, 0x1100, fd),
        _split("control", "to_node", "ivc_bus_control_t", control, base_id + 0x20, 0x1200, fd),
        _split("command", "from_node", "ivc_bus_command_msg_t", command, base_id + 0x40, 0x1300, fd),
        _split("status", "from_node", "ivc_bus_status_t", status, base_id + 0x60, 0x1400, fd),
    )
    return BusProtocol(fd=fd, groups=groups, sensor_bits=bits, torque_shift=torque_shift,
                       q_shifts=q_shifts, qd_shifts=qd_shifts, structure="exact" if encoders is None else "robust",
                       n_modes=tuple(n_modes))


# ----------------------------------------------------------------------------- Python codec

def to_raw(sig: Signal, value: float | int) -> int:
    """Physical value -> saturated bus raw integer (round to nearest)."""
    raw = int(round(value * (1 << sig.shift))) if sig.shift >= 0 else int(round(value / (1 << -sig.shift)))
    return max(sig.raw_min, min(sig.raw_max, raw))


def from_raw(sig: Signal, raw: int) -> float:
    return raw / (1 << sig.shift) if sig.shift >= 0 else raw * float(1 << -sig.shift)


def pack_part(part: Part, values: Mapping[str, float | int], seq: int) -> bytes:
    """Pack one frame for group sequence number `seq` (physical values by signal name; missing signals are 0)."""
    buf = bytearray(part.length)
    for ps in part.signals:
        raw = to_raw(ps.signal, values.get(ps.signal.name, 0))
        buf[ps.offset:ps.offset + ps.signal.nbytes] = (raw & ((1 << ps.signal.bits) - 1)).to_bytes(
            ps.signal.nbytes, "little")
    e2e.protect(part.profile, part.data_id, buf, seq)
    return bytes(buf)


def pack_group(group: Group, values: Mapping[str, float | int], seq: int) -> list[tuple[int, bytes]]:
    """All frames of one group for one tick (group sequence number `seq`), as (can_id, data)."""
    return [(p.can_id, pack_part(p, values, seq)) for p in group.parts]


def unpack_part(part: Part, data: bytes) -> dict[str, float]:
    """Decode one frame's payload signals to physical values (no E2E check here)."""
    out: dict[str, float] = {}
    for ps in part.signals:
        s = ps.signal
        raw = int.from_bytes(data[ps.offset:ps.offset + s.nbytes], "little", signed=s.signed)
        out[s.name] = from_raw(s, raw)
    return out


def encoder_values(counts: Iterable[int], tick: int) -> dict[str, int]:
    """Signal dict for the robust structure's sensor group from encoder counts."""
    vals: dict[str, int] = {"tick": tick & 0xFFFFFFFF}
    for i, c in enumerate(counts):
        vals[f"enc_{i}"] = int(c)
    return vals


def sensor_values(q: Sequence[float], qd: Sequence[float], tick: int, names: Sequence[str]) -> dict[str, float]:
    """Signal dict for the exact structure's sensor group from plant coordinates (``names``:
    :attr:`BusProtocol.coord_names`, one per coordinate)."""
    if len(q) != len(names) or len(qd) != len(names):
        raise ValueError(f"sensor values: {len(q)} q and {len(qd)} qd for {len(names)} coordinates {tuple(names)}")
    vals: dict[str, float] = {"tick": tick & 0xFFFFFFFF}
    for n, v in zip(names, q):
        vals[f"q_{n}"] = float(v)
    for n, v in zip(names, qd):
        vals[f"qd_{n}"] = float(v)
    return vals
