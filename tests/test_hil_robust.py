"""``invctl hil`` on a robust design (control.structure = "robust"): the encoder-count sensor
frame derived from the generated header, its bus load and E2E protection (Python and the node's
C), ``--plant`` validation, and the HIL on a perturbed plant against ``invctl verify --plant``.

The HIL runs for real (native vcan, else User-Mode Linux); it is never skipped.  The design is
shortened (4 periods, 1.5 s hold, 1 kHz, 1.5 Hz servo) to keep the runs short; 1 kHz is also the rate at
which the robust frame must fit classic CAN.
"""
from __future__ import annotations

import importlib.util
import json
import math
import shutil
import re

import cffi
import numpy as np
import pytest

from codegen.cli import main
from codegen.common.resources import firmware_dir
from hil import e2e, protocol
from hil.busload import BusLoadError, bus_load, check_bus_load
from hil.codegen_bus import write_bus_sources
from codegen.ctrlgen.manifest import MANIFEST_FILE, ManifestError, load_manifest

from .fixture_designs import fixture_design
from .hil_realtime import run_realtime

PLANT = "stiffness_scale=1.1,payload_scale=1.5,delay_ticks=1"


@pytest.fixture(scope="module")
def design_dir(tmp_path_factory):
    """tests/fixtures/design_small: 4 periods, 1.5 s hold, 1 kHz and a 1.5 Hz servo (at 1 kHz the preset's
    2 Hz needs a Kd that 2 ticks of delay margin do not leave stable on the corner plants)."""
    return fixture_design(tmp_path_factory.mktemp("design_small"), "design_small")


@pytest.fixture(scope="module")
def iface(design_dir):
    return load_manifest(design_dir / "c")


def _proto(iface, fd: bool):
    enc = next(f.count for f in iface.sensor_fields if f.name == "enc")
    return protocol.build_protocol(fd=fd, sensor_bits=32 if fd else None, torque_shift=iface.torque_shift, encoders=enc)


# ----------------------------------------------------------------------------- frame layout
def test_sensor_frame_derived_from_manifest(iface):
    assert iface.structure == "robust" and iface.q_shifts == ()
    assert [(f.c_type, f.name, f.count) for f in iface.sensor_fields] == [("int32_t", "enc", 2), ("uint32_t", "tick", 1)]
    assert iface.encoder_counts_per_rev == 52428800 and iface.rate_hz == 1000.0
    fd = _proto(iface, True).group("sensor")
    assert [p.length for p in fd.parts] == [16]       # 3 E2E P05 header bytes + tick + 2 counts -> DLC 16
    assert [(s.offset, s.signal.name, s.signal.bits, s.signal.signed, s.signal.c_field) for s in fd.parts[0].signals] == \
        [(3, "tick", 32, False, "tick"), (7, "enc_0", 32, True, "enc[0]"), (11, "enc_1", 32, True, "enc[1]")]
    classic = _proto(iface, False).group("sensor")
    assert [p.length for p in classic.parts] == [6, 6, 6]   # 2 P01 header bytes + one int32 each
    assert {p.profile for p in classic.parts} == {e2e.P01} and {p.profile for p in fd.parts} == {e2e.P05}


def test_manifest_agrees_with_the_header(iface):
    """controller.json and ivc_ctrl.h come from the same numbers (emit.render_all): the HIL reads only
    the manifest, so the header's interface macros and sensor struct must say the same."""
    h = (iface.include_dir / "ivc_ctrl.h").read_text()
    decl = " ".join(f.declaration() + ";" for f in iface.sensor_fields)
    assert f"typedef struct {{ {decl} }} ivc_sensors_t;" in h
    defines = dict(re.findall(r"#define (IVC_[A-Z_0-9]+) ([0-9.]+)u?\b", h))
    assert float(defines["IVC_RATE_HZ"]) == iface.rate_hz
    assert int(defines["IVC_MOVE_TICKS"]) == iface.move_ticks
    assert int(defines["IVC_MAX_GAP_TICKS"]) == iface.max_gap_ticks
    assert int(defines["IVC_TORQUE_Q_SHIFT"]) == iface.torque_shift
    assert int(defines["IVC_ENCODER_COUNTS_PER_REV"]) == iface.encoder_counts_per_rev
    from codegen.ctrlgen.emit import FIRMWARE_SOURCES, HOST_SOURCES
    host_only = set(HOST_SOURCES) - set(FIRMWARE_SOURCES)
    assert sorted(p.name for p in iface.include_dir.glob("*.c") if p.name not in host_only) == list(iface.sources)


def test_manifest_with_another_sensor_layout_is_refused(design_dir, tmp_path):
    c = tmp_path / "c"
    shutil.copytree(design_dir / "c", c)
    m = json.loads((c / MANIFEST_FILE).read_text())
    m["sensor_fields"].insert(1, {"c_type": "int32_t", "name": "vel", "count": 2, "is_array": True,
                                  "size_macro": "IVC_N_JOINTS"})
    (c / MANIFEST_FILE).write_text(json.dumps(m))
    with pytest.raises(ManifestError, match="is not the robust structure's"):
        load_manifest(c)


def test_robust_frame_bus_load(iface):
    classic = _proto(iface, False)
    bl = check_bus_load(classic, 1000.0, 1e6, None, 10)       # must fit classic CAN at 1 kHz
    status_parts = classic.group("status").parts
    # worst-case frame bits with the interframe space: 55 + 10 n (Davis et al. 2007), not the module's function
    bits = lambda n: 55 + 10 * n  # noqa: E731
    want = (3 * bits(6) + 2 * bits(8) + sum(bits(p.length) for p in status_parts) / 10) * 1e-6 * 1000
    assert bl.load == pytest.approx(want)
    print(f"\nrobust frame: {bl.describe()}; {bus_load(_proto(iface, True), 1000.0).describe()}; "
          f"{bus_load(_proto(iface, True), 2000.0).describe()}")
    with pytest.raises(BusLoadError, match=f"fits at most {0.8 / want * 1000:.0f} Hz"):
        check_bus_load(classic, 2000.0, 1e6, None, 10)
    assert bus_load(_proto(iface, True), 2000.0).load < 0.34   # CAN FD 1/5 Mbit/s: one 16-byte frame
    exact = protocol.build_protocol(fd=False)
    assert bus_load(exact, 1000.0).load > 1.0 > bl.load   # the 16-state frame cannot ride classic CAN


# ----------------------------------------------------------------------------- E2E, Python side
@pytest.mark.parametrize("fd", [True, False])
def test_e2e_python_on_robust_frame(iface, fd):
    g = _proto(iface, fd).group("sensor")
    rx = {p.can_id: e2e.E2EReceiver(p.data_id, p.length, 2, p.profile) for p in g.parts}
    seq = 0
    counts = [(-2**31, 2**31 - 1), (-9830400, 6553600), (0, -1)]
    for k, enc in enumerate(counts):
        frames = protocol.pack_group(g, protocol.encoder_values(enc, k), seq)
        seq = e2e.next_seq(g.profile, seq)
        vals = {}
        for (cid, data), part in zip(frames, g.parts):
            st, _ = rx[cid].check(data)
            assert st == (e2e.E2EStatus.INITIAL if k == 0 else e2e.E2EStatus.OK)
            vals.update(protocol.unpack_part(part, data))
            bad = bytearray(data)
            bad[-1] ^= 0x10                                  # a payload bit of the last count byte
            assert not e2e.crc_ok(part.profile, part.data_id, bytes(bad))
        assert (vals["tick"], vals["enc_0"], vals["enc_1"]) == (k, *enc)   # int32 counts, no bus scaling
    cid, data = frames[0]
    assert rx[cid].check(data)[0] == e2e.E2EStatus.REPEATED


# ----------------------------------------------------------------------------- E2E, the node's C
HELPER = r"""
#include <string.h>
#include "ivc_node.h"
static ivc_node_t g_node;
static int g_cmds;
static int cb(void *ctx, uint32_t id, const uint8_t *d, uint8_t len)
{ (void)ctx; (void)d; (void)len; if (ivc_bus_part_lookup(id) == IVC_BUS_COMMAND_FIRST_PART) { ++g_cmds; } return 0; }
int tn_init(void)
{ ivc_node_config_t c = { 1000u, 20u, 10u, 2u }; g_cmds = 0; return ivc_node_init(&g_node, &c, cb, 0); }
int tn_frame(uint32_t id, const uint8_t *d, uint8_t len, uint64_t now) { return (int)ivc_node_on_frame(&g_node, id, d, len, now); }
int32_t tn_enc(int i) { return g_node.last_sensors.enc[i]; }
uint32_t tn_tick(void) { return g_node.last_sensors.tick; }
int tn_cmds(void) { return g_cmds; }
int tn_state(void) { return g_node.ctrl.state; }
uint16_t tn_rej_crc(void) { return g_node.status.rej_crc; }
uint16_t tn_rej_repeated(void) { return g_node.status.rej_repeated; }
"""
CDEF = """
int tn_init(void); int tn_frame(uint32_t id, const uint8_t *d, uint8_t len, uint64_t now);
int32_t tn_enc(int i); uint32_t tn_tick(void); int tn_cmds(void); int tn_state(void);
uint16_t tn_rej_crc(void); uint16_t tn_rej_repeated(void);
"""


@pytest.mark.parametrize("fd", [True, False])
def test_e2e_node_c_on_robust_frame(iface, design_dir, tmp_path, fd):
    """The node (firmware_c/node/ivc_node.c + generated bus code + the generated robust controller,
    strict C99 flags) takes the counts of an intact group and rejects a corrupted or replayed one."""
    from codegen.ctrlgen.encoders import encoder_lsb
    from codegen.ctrlgen.spec import load_spec
    proto = _proto(iface, fd)
    write_bus_sources(proto, tmp_path)
    fw = firmware_dir("node")
    name = f"_tn_robust_{'fd' if fd else 'classic'}"
    ffi = cffi.FFI()
    ffi.cdef(CDEF)
    ffi.set_source(name, HELPER, sources=[str(tmp_path / "ivc_bus.c"), str(fw / "ivc_e2e.c"), str(fw / "ivc_node.c"),
                                          *map(str, iface.source_paths)],
                   include_dirs=[str(tmp_path), str(fw), str(iface.include_dir)],
                   # not -pedantic: cffi's own wrapper casts object to function pointers (the node
                   # itself is built with -pedantic by hil.build_node, test_node_builds_strictly)
                   extra_compile_args=["-std=c99", "-Wall", "-Wextra", "-Werror"])
    spec_ = importlib.util.spec_from_file_location(name, ffi.compile(tmpdir=str(tmp_path)))
    mod = importlib.util.module_from_spec(spec_)
    spec_.loader.exec_module(mod)
    lib = mod.lib
    assert lib.tn_init() == 0
    g = proto.group("sensor")
    q0 = load_spec(design_dir).q_start
    th = np.array([q0[0], q0[1] - q0[0]])
    base = [int(v) for v in np.floor(th / encoder_lsb(iface.encoder_counts_per_rev) + 0.5)]
    seq, now = 0, 0

    def group(k, enc):
        nonlocal seq
        fr = protocol.pack_group(g, protocol.encoder_values(enc, k), seq)
        seq = e2e.next_seq(g.profile, seq)
        return fr

    def feed(frames):
        nonlocal now
        now += 1000
        return [lib.tn_frame(cid, data, len(data), now) for cid, data in frames]

    feed(group(0xFFFFFFFF, [0, 0]))                    # receivers synchronise (INITIAL, data unused)
    for k in range(5):
        enc = [base[0] + 37 * k, base[1] - 11 * k]     # negative and positive counts
        feed(group(k, enc))
        assert (lib.tn_tick(), lib.tn_enc(0), lib.tn_enc(1)) == (k, *enc)
    assert lib.tn_cmds() == 5 and lib.tn_state() == 0  # IDLE, no fault: the controller took each tick
    fr = group(5, [base[0] + 1, base[1] + 1])
    bad = [(cid, bytes(d[:-1]) + bytes([d[-1] ^ 0x01])) for cid, d in fr]
    feed(bad)
    assert lib.tn_rej_crc() == len(fr) and lib.tn_tick() == 4 and lib.tn_cmds() == 5
    feed(fr)                                            # the intact frames of the same tick
    assert lib.tn_tick() == 5 and lib.tn_enc(0) == base[0] + 1 and lib.tn_cmds() == 6
    feed(fr)                                            # replayed
    assert lib.tn_rej_repeated() == len(fr) and lib.tn_cmds() == 6
    # issue 9, finding 8, on the generated controller: FAULT_RESET clears the counters and stays in
    # FAULT; ENABLE leaves it (to IDLE: the arm is at the start)
    gc, cseq = proto.group("control"), 0

    def control(name):
        nonlocal cseq
        frames = protocol.pack_group(gc, {"cmd": protocol.CONTROL_COMMANDS.get(name, 0), "arg": 0}, cseq)
        cseq = e2e.next_seq(gc.profile, cseq)
        return feed(frames)
    control("none")                                     # the control receivers synchronise
    control("stop")
    assert lib.tn_state() == 3
    control("fault_reset")
    assert lib.tn_state() == 3 and lib.tn_rej_crc() == 0 and lib.tn_rej_repeated() == 0
    control("enable")
    assert lib.tn_state() == 0


@pytest.mark.parametrize("fd", [True, False])
def test_node_builds_strictly(iface, tmp_path, fd):
    from hil.build_node import CFLAGS, build_node
    assert {"-Wall", "-Wextra", "-Werror", "-pedantic"} <= set(CFLAGS)
    nb = build_node(_proto(iface, fd), iface.source_paths, [iface.include_dir], tmp_path)
    assert nb.executable.is_file()
    h = (nb.bus_dir / "ivc_bus.h").read_text()
    assert ("IVC_BUS_SENSOR_LEN 16u" in h) if fd else ("IVC_BUS_SENSOR_P2_LEN 6u" in h)


# ----------------------------------------------------------------------------- --plant validation
@pytest.mark.parametrize("spec, needle", [
    ("stiffness_scale=abc", "stiffness_scale must be a number"),
    ("payload_scale=20", "payload_scale must be in [0.1, 10]"),
    ("delay_ticks=1.5", "delay_ticks must be an integer"),
    ("delay_ticks=99", "delay_ticks must be in [0, 16]"),
    ("mass_scale=1.1", "unknown key 'mass_scale'"),
    ("seed=-1", "seed must be >= 0"),
    ("stiffness_scale", "is not KEY=VALUE"),
])
def test_bad_plant_is_refused_before_anything_runs(design_dir, capsys, spec, needle):
    before = sorted(p.name for p in design_dir.iterdir())
    hil_json = design_dir / "hil" / "hil.json"
    old = hil_json.read_bytes() if hil_json.is_file() else None
    assert main(["hil", str(design_dir), "--plant", spec, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "invctl: error: --plant:" in err and needle in err, err
    assert sorted(p.name for p in design_dir.iterdir()) == before
    assert (hil_json.read_bytes() if hil_json.is_file() else None) == old


# ----------------------------------------------------------------------------- the HIL runs
@pytest.fixture(scope="module")
def perturbed(design_dir):
    rc = main(["verify", str(design_dir), "--plant", PLANT, "--quiet"])
    vp = json.loads((design_dir / "verify_plant.json").read_text())
    assert rc == (0 if vp["ok"] else 1)
    assert main(["hil", str(design_dir), "--plant", PLANT, "--quiet"]) == 0
    return vp, json.loads((design_dir / "hil" / "hil.json").read_text())


def test_perturbed_lockstep_within_3db_of_verify(perturbed):
    vp, r = perturbed
    assert r["structure"] == "robust" and r["mode"] == "lockstep"
    assert r["plant"]["spec"] == PLANT and not r["plant"]["nominal"]
    assert (r["plant"]["stiffness_scale"], r["plant"]["payload_scale"], r["plant"]["delay_ticks"]) == (1.1, 1.5, 1)
    assert r["sensor_frame"] == [{"part": "sensor", "can_id": 0x100, "length": 16, "profile": e2e.P05,
                                  "signals": ["tick", "enc_0", "enc_1"]}]
    assert r["first_fault"] is None and r["error"] is None
    assert all(s != "FAULT" for _, s in r["state_changes"]) and r["state_changes"][-1][1] == "HOLD"
    fr = r["frames"]
    assert fr["missing_replies"] == 0 and fr["stale_replies"] == 0
    assert fr["rx_class"]["OK"] + fr["rx_class"]["INITIAL"] == fr["received"] > r["n_ticks"]
    st = r["node_status"]
    for k in ("rej_crc", "rej_sequence", "rej_repeated", "rej_dlc", "rej_unknown_id", "rx_some_lost", "wd_trips"):
        assert st[k] == 0, k
    assert r["log_check"]["failures"] == [] and r["log_check"]["decoded"] == r["log_check"]["frames"]
    # verify's row of the same plant, and the HIL trajectory measured with verify's own figures
    assert not vp["plant"]["faulted"] and r["closed_loop_reference"]["verify_plant"] == vp["plant"]
    hil_peak = r["closed_loop"]["verify_metrics"]["peak_beam_deflection_m"]
    db = 20 * math.log10(hil_peak / vp["plant"]["peak_beam_deflection_m"])
    print(f"\nHIL {PLANT}: peak residual {hil_peak:.4g} m, verify {vp['plant']['peak_beam_deflection_m']:.4g} m "
          f"({db:+.2f} dB), via {r['vcan']}")
    assert abs(db) <= 3.0
    assert r["closed_loop"]["db_vs_verify_plant"] == pytest.approx(db)
    assert r["closed_loop"]["peak_beam_deflection_m"] == pytest.approx(hil_peak, rel=1e-6)
    # the perturbed plant really ran: its residual is not the nominal design's
    assert hil_peak > 1.5 * r["closed_loop_reference"]["design_peak_beam_deflection_m"]


@pytest.mark.hil
def test_realtime_nominal_completes_without_fault(design_dir, perturbed):
    r = run_realtime(design_dir)
    assert r["plant"]["nominal"] and r["structure"] == "robust"
    lat = r["latency_us"]
    print(f"\nrobust real-time at {r['rate_hz']:g} Hz via {r['vcan']}: latency us {lat}, "
          f"missed {r['missed_deadlines']}/{r['n_ticks']}, achieved {r['achieved_rate_hz']:.1f} Hz")
    assert r["first_fault"] is None and r["error"] is None
    assert all(s != "FAULT" for _, s in r["state_changes"]) and "HOLD" in r["states_seen"]
    assert r["replies"] > 0.5 * r["n_ticks"]
    assert 0 < lat["min"] and lat["max"] < 1e6 * (r["n_ticks"] / r["rate_hz"] + 5.0)   # causal, within the run
    assert r["closed_loop"]["verify_metrics"]["stable"]
    assert r["node_exit"]["rc"] == 0


@pytest.mark.hil
def test_classic_can_lockstep(design_dir, perturbed):
    """The robust frame on classic CAN (3 P01 parts per tick at 1 kHz), a short run."""
    assert main(["hil", str(design_dir), "--classic", "--duration", "0.5", "--quiet"]) == 0
    r = json.loads((design_dir / "hil" / "hil.json").read_text())
    assert r["bus"] == "classic CAN" and [p["length"] for p in r["sensor_frame"]] == [6, 6, 6]
    # 3 sensor parts of 6 bytes (115 bits each), 2 command parts of 8 (135) and the status every 10 ticks, at
    # 55 + 10 n worst-case bits per frame: 68.05 % at 1 kHz (test_robust_frame_bus_load derives it)
    assert r["bus_load"] == pytest.approx(0.6805, abs=5e-4)
    assert r["first_fault"] is None and r["frames"]["missing_replies"] == 0
    assert r["node_status"]["rej_crc"] == r["node_status"]["incomplete"] == 0
    assert r["log_check"]["failures"] == []


#: the sequence's plant: mismatched, but one on which this 1 kHz, 1.5 Hz design's forward move itself
#: arrives within 1e-4 m (on PLANT's payload 1.5 it does not: 1.6 mm 1 s after arrival, the slow
#: integrator of issue 8's cfgC)
SEQUENCE_PLANT = "stiffness_scale=0.9,payload_scale=1.2,delay_ticks=1"


@pytest.mark.hil
def test_sequence_move_fault_enable_move_back_lockstep(design_dir, capsys):
    """Issue 9's done-when: a move, a fault, ENABLE and a second move in sequence in lock-step HIL, on
    a mismatched plant, with no torque step larger than the configured rate limit (the node's
    commands as the plant applied them).  The fault is a STOP in the hold (COMMAND); ENABLE holds
    where the arm is, START there runs the move back and the arm arrives at the path's start."""
    from codegen.ctrlgen.plants import END_ERROR_BOUND_M
    assert main(["hil", str(design_dir), "--sequence", "--plant", SEQUENCE_PLANT]) == 0
    out = capsys.readouterr().out
    r = json.loads((design_dir / "hil" / "hil.json").read_text())
    sq = r["sequence"]
    assert r["error"] is None and "sequence IDLE MOVE HOLD FAULT HOLD MOVE HOLD" in out
    assert sq["states"] == ["IDLE", "MOVE", "HOLD", "FAULT", "HOLD", "MOVE", "HOLD"]
    assert r["first_fault"]["reason"] == "COMMAND" and r["first_fault"]["tick"] >= sq["ticks"]["stop"]
    lim = json.loads((design_dir / "c" / "generate.json").read_text())["options"]["torque_rate_limit_nm_s"]
    rate = r["rate_hz"]
    assert sq["torque_step_limit_nm"] == pytest.approx([v / rate for v in lim])
    assert all(0 < a <= b for a, b in zip(sq["max_torque_step_nm"], sq["torque_step_limit_nm"]))
    assert 0 <= sq["start_error_m"] <= END_ERROR_BOUND_M
    # the plant did move back: the state sequence's second MOVE is after ENABLE
    moves = [int(k) for k, s in r["state_changes"] if s == "MOVE"]
    assert len(moves) == 2 and moves[1] >= sq["ticks"]["start_back"] > sq["ticks"]["enable"]


def test_sequence_refused_for_bad_combinations(design_dir, capsys):
    assert main(["hil", str(design_dir), "--sequence", "--fault", "drop:0.01"]) == 2
    assert "--sequence" in capsys.readouterr().err
