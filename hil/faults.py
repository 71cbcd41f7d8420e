"""Fault injection between the plant and the controller node, from a small SPEC grammar.

    SPEC  := ITEM ("," ITEM)*
    ITEM  := "drop:" P            lose a fraction P of sensor frames (sender counter still advances)
           | "corrupt:" P         flip one random bit of a fraction P of frames (the CRC must catch it)
           | "repeat:" P          send a fraction P of frames twice
           | "delay:" K           hold every sensor frame back K ticks
           | "silence:" T0 "-" T1 sensor stays quiet (sends nothing) for simulated time [T0, T1) s
           | "malformed:" KIND ("|" KIND)* [":" P]   extra bad frames, KIND in dlc, unknown_id;
                                  P per tick and kind (default 0.02)
    P in [0, 1], K integer >= 0, times in seconds.  Example: "drop:0.05,corrupt:0.01,silence:2.0-2.3"

The RNG is seeded, so a SPEC plus a seed is a deterministic fault sequence.
"""
from __future__ import annotations

import random
from collections import deque
from dataclasses import dataclass, field

from .protocol import FD_LENGTHS

MALFORMED_KINDS = ("dlc", "unknown_id")
UNKNOWN_ID = 0x7E5  # outside the protocol's id ranges


class FaultSpecError(ValueError):
    pass


@dataclass
class FaultSpec:
    drop: float = 0.0
    corrupt: float = 0.0
    repeat: float = 0.0
    delay: int = 0
    silences: list[tuple[float, float]] = field(default_factory=list)
    malformed: dict[str, float] = field(default_factory=dict)


def _prob(item: str, v: str) -> float:
    try:
        p = float(v)
    except ValueError:
        raise FaultSpecError(f"bad fault spec item {item!r}: {v!r} is not a number") from None
    if not 0.0 <= p <= 1.0:
        raise FaultSpecError(f"bad fault spec item {item!r}: probability {p} not in [0, 1]")
    return p


def parse_spec(spec: str) -> FaultSpec:
    """Parse SPEC; a bad part raises FaultSpecError naming it."""
    fs = FaultSpec()
    if not spec or not spec.strip():
        return fs
    for item in (s.strip() for s in spec.split(",")):
        if not item:
            raise FaultSpecError(f"bad fault spec {spec!r}: empty item")
        kind, sep, rest = item.partition(":")
        if not sep or not rest:
            raise FaultSpecError(f"bad fault spec item {item!r}: expected KIND:VALUE")
        if kind in ("drop", "corrupt", "repeat"):
            setattr(fs, kind, _prob(item, rest))
        elif kind == "delay":
            if not rest.isdigit():
                raise FaultSpecError(f"bad fault spec item {item!r}: delay needs a whole number of ticks")
            fs.delay = int(rest)
        elif kind == "silence":
            a, dash, b = rest.partition("-")
            try:
                t0, t1 = float(a), float(b)
            except ValueError:
                raise FaultSpecError(f"bad fault spec item {item!r}: expected silence:T0-T1 in seconds") from None
            if not dash or t1 <= t0 or t0 < 0:
                raise FaultSpecError(f"bad fault spec item {item!r}: need 0 <= T0 < T1")
            fs.silences.append((t0, t1))
        elif kind == "malformed":
            kinds, _, p = rest.partition(":")
            prob = _prob(item, p) if p else 0.02
            for k in kinds.split("|"):
                if k not in MALFORMED_KINDS:
                    raise FaultSpecError(f"bad fault spec item {item!r}: unknown malformed kind {k!r} "
                                         f"(expected {'|'.join(MALFORMED_KINDS)})")
                fs.malformed[k] = prob
        else:
            raise FaultSpecError(f"bad fault spec item {item!r}: unknown fault {kind!r} "
                                 f"(expected drop, corrupt, repeat, delay, silence, malformed)")
    return fs


@dataclass
class OutFrame:
    can_id: int
    data: bytes
    tick: int          # tick the frame was generated for
    intact: bool       # unmodified first copy of a generated frame
    kind: str = "ok"   # ok, corrupt, repeat, malformed_dlc, malformed_unknown_id, delayed


def wrong_length(n: int) -> int:
    """A valid frame length below n (CAN FD drivers round other lengths up to the DLC table)."""
    return max(L for L in FD_LENGTHS if L < n)


class FaultInjector:
    """Applies a FaultSpec to the sensor frames of each tick."""

    def __init__(self, spec: str | FaultSpec = "", seed: int = 0) -> None:
        self.spec = parse_spec(spec) if isinstance(spec, str) else spec
        self.rng = random.Random(seed)
        self._delayed: deque[tuple[int, list[OutFrame]]] = deque()
        self.counts: dict[str, int] = {k: 0 for k in ("drop", "corrupt", "repeat", "delayed", "silenced_ticks",
                                                      "malformed_dlc", "malformed_unknown_id")}
        self.events: list[tuple[int, str]] = []

    def silenced(self, t: float) -> bool:
        return any(t0 <= t < t1 for t0, t1 in self.spec.silences)

    def note_silent_tick(self, tick: int) -> None:
        self.counts["silenced_ticks"] += 1

    def process(self, tick: int, frames: list[tuple[int, bytes]]) -> list[OutFrame]:
        """Frames to put on the bus this tick for the sensor frames generated at `tick`."""
        s, rng = self.spec, self.rng
        out: list[OutFrame] = []
        for can_id, data in frames:
            if s.drop and rng.random() < s.drop:
                self.counts["drop"] += 1
                self.events.append((tick, "drop"))
                continue
            if s.corrupt and rng.random() < s.corrupt:
                b = bytearray(data)
                pos = rng.randrange(len(b))
                b[pos] ^= 1 << rng.randrange(8)
                self.counts["corrupt"] += 1
                self.events.append((tick, "corrupt"))
                out.append(OutFrame(can_id, bytes(b), tick, False, "corrupt"))
                continue
            out.append(OutFrame(can_id, data, tick, True))
            if s.repeat and rng.random() < s.repeat:
                self.counts["repeat"] += 1
                self.events.append((tick, "repeat"))
                out.append(OutFrame(can_id, data, tick, False, "repeat"))
        if s.delay:
            self._delayed.append((tick + s.delay, out))
            out = []
            while self._delayed and self._delayed[0][0] <= tick:
                released = self._delayed.popleft()[1]
                self.counts["delayed"] += len(released)
                out += released
        if frames:
            ref_id, ref = frames[0]
            if "dlc" in s.malformed and rng.random() < s.malformed["dlc"]:
                self.counts["malformed_dlc"] += 1
                self.events.append((tick, "malformed_dlc"))
                out.append(OutFrame(ref_id, ref[:wrong_length(len(ref))], tick, False, "malformed_dlc"))
            if "unknown_id" in s.malformed and rng.random() < s.malformed["unknown_id"]:
                self.counts["malformed_unknown_id"] += 1
                self.events.append((tick, "malformed_unknown_id"))
                out.append(OutFrame(UNKNOWN_ID, ref[:8], tick, False, "malformed_unknown_id"))
        return out
