"""Protocol, DBC, generated C codec, E2E and bus load: no vcan needed."""
from __future__ import annotations

import random
from pathlib import Path

import cantools
import cffi
import pytest

from codegen.common.resources import firmware_dir
from hil import busload, dbc, e2e, protocol
from hil.codegen_bus import render_bus_sources, write_bus_sources
from hil.faults import FaultInjector, FaultSpecError, parse_spec

STUB = Path(__file__).parent / "fixtures" / "stub_ctrl"


@pytest.mark.parametrize("fd", [True, False])
def test_dbc_decodes_python_packed_frames(fd, tmp_path):
    proto = protocol.build_protocol(fd=fd)
    db = cantools.database.load_file(str(dbc.write_dbc(proto, tmp_path / "bus.dbc")))
    rng = random.Random(1)
    q = [rng.uniform(-3, 3) for _ in range(8)]
    qd = [rng.uniform(-50, 50) for _ in range(8)]
    vals = protocol.sensor_values(q, qd, 123456, proto.coord_names)
    for cid, data in protocol.pack_group(proto.group("sensor"), vals, seq=37):
        part = proto.part_by_id(cid)
        dec = db.decode_message(cid, data)
        mine = protocol.unpack_part(part, data)
        if part.profile == e2e.P01:
            assert dec["Counter"] == 37 % 15 and dec["Counter"] + 15 * dec["SeqHi"] == 37
        else:
            assert dec["Counter"] == 37 and dec["CRC"] == data[0] | data[1] << 8
        for name, v in mine.items():
            assert dec[name] == pytest.approx(v, abs=0, rel=0), name  # powers of two: exact
            assert v == pytest.approx(vals[name], abs=2.0 ** -part.signals[0].signal.shift if name != "tick" else 0)


def test_classic_int32_and_fd_layouts():
    assert [p.length for p in protocol.build_protocol(fd=True).group("sensor").parts] == [64]
    assert [p.length for p in protocol.build_protocol(fd=True, sensor_bits=32).group("sensor").parts] == [64, 12]
    assert len(protocol.build_protocol(fd=False).group("sensor").parts) == 9
    with pytest.raises(ValueError, match="part index has 4 bits"):
        protocol.build_protocol(fd=False, sensor_bits=32)


def test_crc_profile1_and_profile5_conventions():
    # init 0x00, no final xor: CRC of the data id bytes alone equals the raw J1850 register
    assert e2e.crc8_j1850(b"123456789") == 0x37  # CRC-8/0x1D, init 0, xorout 0 check value
    assert e2e.crc8_p01(0x1234, b"") == e2e.crc8_j1850(bytes([0x34, 0x12]))
    assert e2e.crc16_ccitt_false(b"123456789") == 0x29B1  # CRC-16/CCITT-FALSE check value

    def bitwise(data: bytes, c: int = 0xFFFF) -> int:       # the CRC's definition, bit by bit
        for b in data:
            c ^= b << 8
            for _ in range(8):
                c = ((c << 1) ^ 0x1021) & 0xFFFF if c & 0x8000 else (c << 1) & 0xFFFF
        return c

    rng = __import__("random").Random(5)
    for n in (0, 1, 2, 7, 16, 62, 64):
        data = bytes(rng.randrange(256) for _ in range(n))
        assert e2e.crc16_ccitt_false(data) == bitwise(data)
        assert e2e.crc16_ccitt_false(data, 0x1D0F) == bitwise(data, 0x1D0F)


def test_profile_per_bus():
    # CAN FD frames (up to 64 bytes) carry Profile 5 CRC-16; classic 8-byte frames Profile 1
    for fd, bits in ((True, 24), (True, 32), (False, 24)):
        proto = protocol.build_protocol(fd=fd, sensor_bits=bits)
        for g in proto.groups:
            assert {p.profile for p in g.parts} == {g.profile} == {e2e.P05 if fd else e2e.P01}
            assert all(p.length <= e2e.P01_MAX_LEN for p in g.parts if p.profile == e2e.P01)


def test_busload_figures_and_refusal():
    fd = protocol.build_protocol(fd=True)
    bl = busload.check_bus_load(fd, 1000, 1e6, 5e6)
    assert 0.2 < bl.load < 0.3
    # the published worst case of an 11-bit-id frame with its interframe space (Davis et al. 2007): 55 + 10 n,
    # 135 bits for 8 bytes
    assert [busload.classic_frame_bits(n) for n in range(9)] == [55 + 10 * n for n in range(9)]
    assert busload.classic_frame_bits(8) == 135
    classic = protocol.build_protocol(fd=False)
    with pytest.raises(busload.BusLoadError, match=r"load 1\d\d\.\d% exceeds the 80% limit"):
        busload.check_bus_load(classic, 1000, 1e6, None)
    assert busload.check_bus_load(classic, 500, 1e6, None).load < 0.8


def test_fault_spec_grammar():
    fs = parse_spec("drop:0.05,delay:3,corrupt:0.01,repeat:0.01,silence:2.0-2.3,malformed:dlc|unknown_id")
    assert fs.drop == 0.05 and fs.delay == 3 and fs.silences == [(2.0, 2.3)] and set(fs.malformed) == {"dlc", "unknown_id"}
    for bad, part in [("drop:2", "drop:2"), ("jitter:1", "jitter"), ("silence:3-2", "silence:3-2"),
                      ("malformed:crc", "crc"), ("delay:x", "delay:x"), ("drop", "drop")]:
        with pytest.raises(FaultSpecError, match=part):
            parse_spec(bad)
    a, b = FaultInjector("drop:0.3,corrupt:0.3", seed=5), FaultInjector("drop:0.3,corrupt:0.3", seed=5)
    fr = [(0x100, bytes(64))]
    assert [[f.data for f in a.process(k, fr)] for k in range(50)] == [[f.data for f in b.process(k, fr)] for k in range(50)]


def test_templates_render_strict_with_banner():
    src = render_bus_sources(protocol.build_protocol(fd=True))
    assert all("DO NOT EDIT" in t.splitlines()[0] for t in src.values())


# ------------------------------------------------------------------ C vs Python (cffi)

CDEF = """
typedef struct { int32_t q[8]; int32_t qd[8]; uint32_t tick; } ivc_sensors_t;
typedef struct { int32_t u[2]; uint8_t state; uint8_t fault_reason; uint32_t flags; } ivc_command_t;
typedef struct { ivc_command_t cmd; uint32_t tick; } ivc_bus_command_msg_t;
typedef struct { uint16_t data_id; uint8_t length; uint8_t profile; uint8_t max_delta; uint8_t sync_init;
                 uint8_t sync; int16_t last; } ivc_e2e_rx_t;
void ivc_e2e_rx_init(ivc_e2e_rx_t *rx, uint16_t data_id, uint8_t length, uint8_t profile, uint8_t max_delta);
int ivc_e2e_check(ivc_e2e_rx_t *rx, const uint8_t *data, size_t len, uint8_t *lost);
uint8_t ivc_crc8_p01(uint16_t data_id, const uint8_t *data_after_crc, size_t n);
uint16_t ivc_crc16_p05(uint16_t data_id, const uint8_t *data_after_crc, size_t n);
void ivc_bus_unpack_sensor(unsigned part, const uint8_t *data, ivc_sensors_t *dst);
void ivc_bus_pack_command(unsigned part, const ivc_bus_command_msg_t *src, uint8_t *data);
void ivc_e2e_protect(uint8_t profile, uint16_t data_id, uint8_t *data, size_t len, uint16_t seq);
uint16_t ivc_e2e_seq(uint8_t profile, const uint8_t *data);
"""


@pytest.fixture(scope="module", params=[True, False], ids=["fd", "classic"])
def clib(request, tmp_path_factory):
    fd = request.param
    out = tmp_path_factory.mktemp("cffi_fd" if fd else "cffi_classic")
    proto = protocol.build_protocol(fd=fd)
    write_bus_sources(proto, out)
    ffi = cffi.FFI()
    ffi.cdef(CDEF)
    fw = firmware_dir("node")
    ffi.set_source(f"_ivc_bus_{'fd' if fd else 'classic'}", '#include "ivc_bus.h"\n#include "ivc_e2e.h"',
                   sources=[str(out / "ivc_bus.c"), str(fw / "ivc_e2e.c")],
                   include_dirs=[str(out), str(fw), str(STUB)], extra_compile_args=["-std=c99", "-Wall", "-Werror"])
    lib_path = ffi.compile(tmpdir=str(out))
    import importlib.util
    spec = importlib.util.spec_from_file_location(f"_ivc_bus_{'fd' if fd else 'classic'}", lib_path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.ffi, mod.lib, proto


@pytest.mark.parametrize("profile,length", [(e2e.P01, 8), (e2e.P01, 4), (e2e.P05, 64), (e2e.P05, 16)])
def test_c_and_python_e2e_classify_identically(clib, profile, length):
    """Random sequences (in order, repeats, jumps, bad CRC, bad length, no data): same status, lost
    count and state in C and Python."""
    ffi, lib, _ = clib
    rng = random.Random(42 + profile + length)
    mod = e2e.SEQ_MOD[profile]
    seen = set()
    for max_delta in (1, 2, 4):
        for trial in range(20):
            py = e2e.E2EReceiver(0x1100, length, max_delta, profile)
            c = ffi.new("ivc_e2e_rx_t *")
            lib.ivc_e2e_rx_init(c, 0x1100, length, profile, max_delta)
            seq = rng.randrange(mod)
            for _ in range(200):
                r = rng.random()
                seq = (seq + (1 if r < 0.6 else rng.randrange(0, mod))) % mod
                data = bytearray(rng.randbytes(length))
                e2e.protect(profile, 0x1100, data, seq)
                if profile == e2e.P01 and rng.random() < 0.03:   # invalid counter 0xF, valid CRC
                    data[1] |= 0x0F
                    data[0] = e2e.crc8_p01(0x1100, bytes(data[1:]))
                if rng.random() < 0.1:
                    data[rng.randrange(length)] ^= 1 << rng.randrange(8)
                if rng.random() < 0.05:
                    data = data[:-1]
                lost = ffi.new("uint8_t *")
                if rng.random() < 0.02:
                    cs, ps = lib.ivc_e2e_check(c, ffi.NULL, 0, lost), py.check(None)
                else:
                    cs, ps = lib.ivc_e2e_check(c, bytes(data), len(data), lost), py.check(bytes(data))
                assert (cs, lost[0]) == (int(ps[0]), ps[1])
                assert (c.last, c.sync) == (py.last, py.sync)
                seen.add(ps[0])
    assert lib.ivc_crc8_p01(0x1234, b"abc", 3) == e2e.crc8_p01(0x1234, b"abc")
    assert lib.ivc_crc16_p05(0x1234, b"abc", 3) == e2e.crc16_p05(0x1234, b"abc")
    assert seen >= {e2e.E2EStatus.OK, e2e.E2EStatus.OK_SOME_LOST, e2e.E2EStatus.REPEATED, e2e.E2EStatus.SYNC,
                    e2e.E2EStatus.WRONG_SEQUENCE, e2e.E2EStatus.WRONG_CRC, e2e.E2EStatus.MALFORMED_DLC,
                    e2e.E2EStatus.INITIAL, e2e.E2EStatus.NO_NEW_DATA}


def test_c_unpacks_python_sensor_frames_into_controller_raw(clib):
    ffi, lib, proto = clib
    rng = random.Random(3)
    q = [rng.uniform(-3, 3) for _ in range(8)]
    qd = [rng.uniform(-50, 50) for _ in range(8)]
    s = ffi.new("ivc_sensors_t *")
    for cid, data in protocol.pack_group(proto.group("sensor"), protocol.sensor_values(q, qd, 77, proto.coord_names), 3):
        lib.ivc_bus_unpack_sensor(proto.part_by_id(cid).index, data, s)
    assert s.tick == 77
    lsb_q = 2.0 ** -(proto.q_shifts[0] - (32 - proto.sensor_bits))
    for i in range(8):
        assert s.q[i] / 2.0 ** proto.q_shifts[i] == pytest.approx(q[i], abs=lsb_q)
        assert s.qd[i] / 2.0 ** proto.qd_shifts[i] == pytest.approx(qd[i], abs=2.0 ** -(proto.qd_shifts[i] - 8))


def test_c_command_pack_decodes_with_cantools(clib, tmp_path):
    ffi, lib, proto = clib
    db = cantools.database.load_file(str(dbc.write_dbc(proto, tmp_path / "b.dbc")))
    m = ffi.new("ivc_bus_command_msg_t *")
    m.cmd.u[0] = int(-1.75 * 65536)
    m.cmd.u[1] = int(3.5 * 65536)
    m.cmd.state, m.cmd.fault_reason, m.tick = 1, 0, 4242
    got = {}
    for p in proto.group("command").parts:
        buf = ffi.new(f"uint8_t[{p.length}]")
        lib.ivc_bus_pack_command(p.index, m, buf)
        lib.ivc_e2e_protect(p.profile, p.data_id, buf, p.length, 9)
        data = bytes(ffi.buffer(buf))
        rx = e2e.E2EReceiver(p.data_id, p.length, profile=p.profile)
        assert rx.check(data)[0] == e2e.E2EStatus.INITIAL and e2e.seq_of(p.profile, data) == 9
        got.update(db.decode_message(p.can_id, data))
    assert got["u0"] == -1.75 and got["u1"] == 3.5 and got["tick"] == 4242 and got["state"] == 1
