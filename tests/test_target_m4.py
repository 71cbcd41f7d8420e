"""The controller on its target (issue 11): the Cortex-M4 build in the Unicorn emulator.

Runs on the checked-in designs (no design run): the robust fixture (the default structure; 1 kHz,
4 periods, not the preset) through ``invctl verify --target cortex-m4``, and the exact fixture's
q31 build for a few steps. The emulator, capstone and pyelftools come with the test extra, the cross
compiler and newlib from scripts/setup.sh test."""
from __future__ import annotations

import json

import numpy as np
import pytest

from codegen.cli import main
from codegen.ctrlgen.target_m4 import instruction_cycles

from .fixture_designs import FIXTURES, fixture_design



@pytest.mark.parametrize("mnemonic, ops, cycles, branch", [
    ("adds", "r0, r1, r2", 1, False), ("mul", "r0, r1, r2", 1, False), ("smull", "r0, r1, r2, r3", 1, False),
    ("smlal", "r0, r1, r2, r3", 1, False), ("sdiv", "r0, r1, r2", 12, False), ("ldr", "r0, [r1, #4]", 2, False),
    ("str.w", "r0, [r1]", 2, False), ("ldrd", "r0, r1, [r2]", 2, False), ("push", "{r4, r5, r6, lr}", 5, False),
    ("pop", "{r4, r5, pc}", 4, True), ("ldm.w", "r0, {r1, r2, r3}", 4, False), ("bne", "#0x40", 1, True),
    ("bl", "#0x100", 1, True), ("bx", "lr", 1, True), ("cbz", "r0, #0x20", 1, True), ("it", "eq", 1, False),
    ("addeq", "r0, r0, #1", 1, False), ("vmul.f32", "s0, s1, s2", 1, False), ("vfma.f32", "s0, s1, s2", 3, False),
    ("vdiv.f32", "s0, s1, s2", 14, False), ("vldr", "s0, [r0]", 2, False), ("vpush", "{s16, s17, s18}", 4, False),
    ("vpop", "{d8-d11}", 1 + 4, False),
])
def test_cycle_table(mnemonic, ops, cycles, branch):
    """The documented table (target_m4 module docstring), instruction by instruction."""
    assert instruction_cycles(mnemonic, ops) == (cycles, branch)


@pytest.fixture(scope="module")
def robust_target(tmp_path_factory):
    d = fixture_design(tmp_path_factory.mktemp("m4"), "design_small")
    (d / "verify.json").write_text(json.dumps({"ok": True, "kept": "from an earlier verify"}))
    rc = main(["verify", str(d), "--target", "cortex-m4", "--quiet"])
    return rc, json.loads((d / "verify.json").read_text()), d


def test_verify_target_cortex_m4_robust(robust_target, capsys):
    rc, doc, _ = robust_target
    m4 = doc["cortex_m4"]
    assert rc == 0 and m4["ok"] and all(m4["checks"].values())
    assert doc["kept"] == "from an earlier verify"          # the rest of verify.json stays
    q, f = m4["q31"], m4["float32"]
    assert q["bit_exact_mismatches"] == 0 and q["step_mismatches_vs_host"] == 0 and q["law_mismatches_vs_python"] == 0
    assert q["steps"] == 288
    # issue 11's budget on the default structure: <= 20,000 cycles, <= 128 KiB flash, <= 4 KiB stack
    assert 1000 < q["cycles_per_step_estimate"]["median"] <= 20_000
    assert q["instructions_per_step"]["min"] <= q["instructions_per_step"]["median"] <= q["instructions_per_step"]["max"]
    assert q["cycles_per_step_estimate"]["median"] >= q["instructions_per_step"]["median"]   # no instruction is free
    assert q["flash_bytes"] == q["text_bytes"] + q["rodata_bytes"] <= 128 * 1024
    assert 0 < q["stack_bytes"] <= 4096 and q["ram_bytes"] > 0
    assert q["tick_budget_fraction"] == pytest.approx(q["cycles_per_step_estimate"]["median"] / (m4["cpu_hz"] / m4["rate_hz"]),
                                                      rel=1e-3)
    assert f["max_rel_error"] <= f["bound_rel"] == 1e-4 and f["cycles_per_step_estimate"]["median"] > 0
    # float32: table trig, no contraction: the target computes the host build's bits
    assert f["bit_exact_mismatches"] == 0 and f["step_mismatches_vs_host"] == 0 and f["law_mismatches_vs_host"] == 0
    assert m4["cpu_hz"] == 168e6 and m4["max_tick_fraction"] == 0.5


def test_verify_target_refuses_without_sources(tmp_path, capsys):
    d = fixture_design(tmp_path, "design_small", generate=False)
    assert main(["verify", str(d), "--target", "cortex-m4", "--quiet"]) == 2
    assert "generate.json not found" in capsys.readouterr().err and not (d / "verify.json").exists()


def test_exact_law_on_the_target_is_bit_exact(tmp_path):
    """The paper's exact law (q31, 3+3 modes) on the emulated M4: a few steps and law samples, bit
    for bit with the host build and the Python integer model; the instruction count shows why the
    robust structure is the default on this target."""
    from codegen.ctrlgen.emit import render_all
    from codegen.ctrlgen.generate import Options, build_controller
    from codegen.ctrlgen.verify import build
    from codegen.ctrlgen.verify_m4 import run_build, sensor_vectors
    c = build_controller(FIXTURES / "design_exact", Options())
    files = render_all(c)
    for n, t in files.items():
        (tmp_path / n).write_text(t)
    rows = sensor_vectors(c, build(files), 3)
    res = run_build(c, files, tmp_path, rows, 168e6, law_samples=6)
    assert res["bit_exact_mismatches"] == 0 and res["steps"] == 3
    assert res["instructions_per_step"]["median"] > 50_000


def test_emulated_controller_faults_on_an_implausible_pose(robust_target, tmp_path):
    """The image's state machine, not only its law: encoder counts far off the path in the first
    step are IMPLAUSIBLE on the target too (state FAULT, reason 7), and the sensor bytes the
    emulator writes have the struct's layout (int32 counts, then the uint32 tick)."""
    _, _, d = robust_target
    from codegen.ctrlgen.verify_m4 import _sensor_bytes
    from codegen.ctrlgen.target_m4 import M4Emulator, build_image
    from codegen.ctrlgen.emit import FIRMWARE_SOURCES
    img = build_image(d / "c", "q31", FIRMWARE_SOURCES, tmp_path)
    em = M4Emulator(img)
    em.call("ivc_m4_init")
    em.write("ivc_m4_sensors", np.array([0, 0, 0], np.uint32).tobytes())
    em.call("ivc_m4_step")            # IDLE, far off the path: IMPLAUSIBLE
    out = em.read("ivc_m4_command")
    assert out[8] == 3 and out[9] == 7, out
    assert _sensor_bytes(np.array([1, -1]), 5) == np.array([1, 0xFFFFFFFF, 5], np.uint32).tobytes()


@pytest.mark.parametrize("cpu_hz, warns", [(168e6, False), (16e6, True)])
def test_generate_for_cortex_m4_prints_the_budget(tmp_path, capsys, cpu_hz, warns):
    """generate --target cortex-m4 prints the emulator's estimate and warns past [target]
    max_tick_fraction (a 16 MHz core cannot give the robust law half of a 1 kHz tick)."""
    d = tmp_path / "design"
    d.mkdir()
    doc = json.loads((FIXTURES / "design_small" / "design.json").read_text())
    doc["config"]["target"]["cpu_hz"] = cpu_hz
    (d / "design.json").write_text(json.dumps(doc))
    assert main(["generate", str(d), "--target", "cortex-m4", "--quiet"]) == 0
    out, err = capsys.readouterr()
    line = next(ln for ln in out.splitlines() if ln.startswith("cortex-m4 estimate:"))
    assert f"at {cpu_hz / 1e6:g} MHz" in line and "flash" in line and "stack" in line
    assert ("warning: ivc_ctrl_step takes" in err) == warns
    # the Makefile for the user's firmware build: the one Cortex-M4 flag set, every firmware source
    from codegen.common.cbuild import CORTEX_M4_FLAGS
    from codegen.ctrlgen.emit import FIRMWARE_SOURCES
    mk = (d / "c" / "Makefile").read_text()
    assert [ln for ln in mk.splitlines() if ln.startswith("CFLAGS = ")] == ["CFLAGS = " + " ".join(CORTEX_M4_FLAGS)]
    assert all((d / "c" / n).is_file() and n in mk for n in FIRMWARE_SOURCES)


def test_verify_json_records_of_the_same_sources_are_kept_and_others_dropped(robust_target, tmp_path, capsys):
    """Plain verify after ``--target`` keeps the emulator's record of the same C (it used to drop it) and drops
    one of other sources; ``--target`` drops a host verification of other sources instead of merging into it."""
    import shutil
    _, doc, d0 = robust_target
    d = tmp_path / "d"
    shutil.copytree(d0, d)
    m4 = doc["cortex_m4"]
    assert len(m4["sources_sha256"]) == 64
    assert main(["verify", str(d), "--no-mismatch", "--quiet"]) == 0
    host = json.loads((d / "verify.json").read_text())
    assert host["sources_sha256"] == m4["sources_sha256"] and host["cortex_m4"] == m4
    assert "kept" not in host                      # the earlier host record is replaced by this one
    host["cortex_m4"]["sources_sha256"] = "0" * 64
    (d / "verify.json").write_text(json.dumps(host))
    capsys.readouterr()
    assert main(["verify", str(d), "--no-mismatch"]) == 0
    again = json.loads((d / "verify.json").read_text())
    assert "cortex_m4" not in again and again["ok"]
    assert "cortex_m4 record was of other sources and is dropped" in capsys.readouterr().err
    again["sources_sha256"] = "f" * 64
    (d / "verify.json").write_text(json.dumps(again))
    assert main(["verify", str(d), "--target", "cortex-m4"]) == 0
    last = json.loads((d / "verify.json").read_text())
    assert set(last) == {"cortex_m4"} and last["cortex_m4"]["sources_sha256"] == m4["sources_sha256"]
    assert "host verification there was of other sources and is dropped" in capsys.readouterr().err
