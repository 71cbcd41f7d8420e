"""DBC generation with cantools from the protocol description (hil.protocol)."""
from __future__ import annotations

from pathlib import Path

import cantools
from cantools.database.can import Database, Message, Node, Signal as CSignal
from cantools.database.conversion import BaseConversion

from . import e2e
from .protocol import BusProtocol, Part

PLANT, NODE = "PLANT", "CTRL"


def _message(part: Part, fd: bool, sender: str, receiver: str) -> Message:
    if part.profile == e2e.P01:
        sigs = [CSignal("CRC", 0, 8, receivers=[receiver], comment="E2E P01 CRC-8 0x1D (init 0, xorout 0)"),
                CSignal("Counter", 8, 4, receivers=[receiver], comment="E2E P01 alive counter 0..14"),
                CSignal("SeqHi", 12, 4, receivers=[receiver],
                        comment="group sequence extension: sequence = Counter + 15 * SeqHi")]
    else:
        sigs = [CSignal("CRC", 0, 16, byte_order="little_endian", receivers=[receiver],
                        comment="E2E P05 CRC-16/CCITT-FALSE over bytes 2.. then data id low, high"),
                CSignal("Counter", 16, 8, receivers=[receiver], comment="E2E P05 counter 0..255 (group sequence)")]
    for ps in part.signals:
        s = ps.signal
        conv = BaseConversion.factory(scale=2.0 ** -s.shift, offset=0)
        sigs.append(CSignal(s.name, ps.offset * 8, s.bits, byte_order="little_endian", is_signed=s.signed,
                            conversion=conv, unit=s.unit or None, receivers=[receiver]))
    return Message(part.can_id, part.name, part.length, sigs, senders=[sender], is_fd=fd,
                   comment=f"group {part.group} part {part.index}; E2E profile {part.profile}, data id 0x{part.data_id:04X}")


def build_database(proto: BusProtocol) -> Database:
    msgs = []
    for g in proto.groups:
        sender, receiver = (PLANT, NODE) if g.direction == "to_node" else (NODE, PLANT)
        msgs += [_message(p, proto.fd, sender, receiver) for p in g.parts]
    db = Database(messages=msgs, nodes=[Node(PLANT), Node(NODE)])
    db.refresh()
    return db


def write_dbc(proto: BusProtocol, path: str | Path) -> Path:
    path = Path(path)
    cantools.database.dump_file(build_database(proto), str(path), database_format="dbc")
    return path
