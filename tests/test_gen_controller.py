"""invctl generate / the generated controller: determinism, strict build, bit-exact C vs Python
integers, accuracy, state machine, saturation, sanitizer, bad input, Cortex-M4 (issue 3)."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

from codegen import cbuild
from codegen.cli import main

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="session")
def design_dir(tmp_path_factory, design_result):
    from codegen.report import write_design
    d = tmp_path_factory.mktemp("gen") / "design"
    d.mkdir()
    write_design(design_result, d)
    return d


@pytest.fixture(scope="session")
def ctrl(design_dir):
    from codegen.ctrlgen.emit import render_all
    from codegen.ctrlgen.generate import Options, build_controller
    c = build_controller(design_dir, Options())
    return c, render_all(c)


@pytest.fixture(scope="session")
def cc(ctrl):
    from codegen.ctrlgen.verify import CController, build
    ffi, lib = build(ctrl[1])
    return ffi, lib


def test_generate_cli_is_byte_identical(design_dir, tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["generate", str(design_dir), "--out", str(a), "--quiet"]) == 0
    assert "law op counts" in capsys.readouterr().out
    assert main(["generate", str(design_dir), "--out", str(b), "--quiet"]) == 0
    names = sorted(os.listdir(a))
    assert names == sorted(os.listdir(b))
    for n in names:
        assert (a / n).read_bytes() == (b / n).read_bytes(), n
    h = (a / "ivc_ctrl.h").read_text()
    assert "DO NOT EDIT" in h and "#define IVC_NX 8" in h and "IVC_SENSOR_Q_SHIFT_QD" in h
    assert "Makefile" not in names


def test_bad_design_dir_exit_2(tmp_path, capsys):
    assert main(["generate", str(tmp_path / "missing")]) == 2
    assert "does not exist" in capsys.readouterr().err
    (tmp_path / "design.json").write_text("{not json")
    assert main(["generate", str(tmp_path)]) == 2
    assert "not valid JSON" in capsys.readouterr().err
    (tmp_path / "design.json").write_text(json.dumps({"model": {}}))
    assert main(["generate", str(tmp_path)]) == 2
    assert "missing field" in capsys.readouterr().err


def test_reference_and_law_bit_exact(ctrl, cc):
    from codegen.ctrlgen import envelope
    from codegen.ctrlgen.reference import eval_ref
    from codegen.ctrlgen.verify import CController, int_inputs, python_law, stack_inputs
    c, _ = ctrl
    x = CController(*cc)
    k = np.arange(c.tables.move_ticks + 1)
    r, rf = x.ref_batch(k)
    p, pd, pdd, fl = eval_ref(c.tables, k)
    np.testing.assert_array_equal(r, np.stack([p, pd, pdd], axis=1))
    assert p[-1] == c.tables.span and pd[-1] == 0 and pdd[-1] == 0  # invariance in integers
    assert not fl.any() and not rf.any()
    smp = envelope.samples(c.spec, c.tables, c.nominal_x, 10_000, seed=7)
    qi = int_inputs(c, smp)
    u_c, f_c = x.law_batch(stack_inputs(c, qi))
    u_py, f_py = python_law(c, qi)
    np.testing.assert_array_equal(u_c, u_py)
    np.testing.assert_array_equal(f_c, f_py)
    assert not f_c.any()


def test_accuracy_against_float_law(ctrl, cc):
    from codegen.ctrlgen import envelope
    from codegen.ctrlgen.verify import CController, float_law, int_inputs, stack_inputs
    c, _ = ctrl
    x = CController(*cc)
    smp = envelope.samples(c.spec, c.tables, c.nominal_x, 1000, seed=3)
    u_c, _ = x.law_batch(stack_inputs(c, int_inputs(c, smp)))
    u_ref = float_law(c, smp)
    rel = np.max(np.abs(u_c * 2.0 ** -c.q_torque - u_ref)) / np.max(np.abs(u_ref))
    print("q31 max relative torque error", rel)
    assert rel < 1e-5


def _rest_raw(c, q):
    sq = np.array(c.sensor_q)
    x = np.concatenate([q, np.zeros(len(q))])
    return np.floor(x * 2.0 ** sq + 0.5).astype(np.int64)


def test_state_machine(ctrl, cc):
    from codegen.ctrlgen.verify import CController
    c, _ = ctrl
    x = CController(*cc)
    raw = _rest_raw(c, c.spec.q_start)
    n = len(c.spec.q_start)
    u, st, fr, fl = x.step(raw[:n], raw[n:])
    assert st == 0 and fr == 0 and fl == 0
    np.testing.assert_allclose(np.array(u) * 2.0 ** -c.q_torque, c.u_start, atol=1e-4)  # IDLE holds the start
    assert x.lib.ivc_ctrl_start(x.c) == 0
    assert x.lib.ivc_ctrl_start(x.c) != 0            # only from IDLE
    sq = np.array(c.sensor_q)
    traj = np.floor(c.nominal_x * 2.0 ** sq + 0.5).astype(np.int64)  # sensors follow the design's motion
    states = [x.step(traj[k, :n], traj[k, n:])[1] for k in range(c.tables.move_ticks + 2)]
    raw = traj[c.tables.move_ticks + 2]
    assert states[0] == 1 and states[c.tables.move_ticks - 1] == 1 and states[-1] == 2
    x.lib.ivc_ctrl_fault(x.c, 3)
    u, st, fr, _ = x.step(raw[:n], raw[n:])
    assert st == 3 and fr == 3
    np.testing.assert_allclose(np.array(u) * 2.0 ** -c.q_torque, c.u_end, atol=1e-6)  # hold torque of the end
    assert x.step(raw[:n], raw[n:])[1] == 3
    assert x.lib.ivc_ctrl_start(x.c) != 0            # FAULT is left only through enable
    assert x.lib.ivc_ctrl_enable(x.c) == 0
    raw = _rest_raw(c, c.spec.q_start)
    assert x.step(raw[:n], raw[n:])[1] == 0
    # watchdog: a repeated sensor tick
    x.step(raw[:n], raw[n:], tick=x.tick - 1)
    assert (x.c.state, x.c.fault_reason) == (3, 1)


def test_saturation_and_bad_input_fault(ctrl, cc):
    from codegen.ctrlgen.verify import CController
    c, _ = ctrl
    n = len(c.spec.q_start)
    raw = _rest_raw(c, c.spec.q_start)
    x = CController(*cc)
    bad = raw.copy()
    bad[3] = 2**31 - 1
    _, st, fr, _ = x.step(bad[:n], bad[n:])
    assert (st, fr) == (3, 2)
    x = CController(*cc)
    far = raw.copy()
    far[n + 2:] = 2**31 - 2                       # modal rates far outside the envelope
    _, st, fr, fl = x.step(far[:n], far[n:])
    assert (st, fr) == (3, 4) and fl & 1


def test_sanitizer_clean(ctrl):
    from codegen.ctrlgen import envelope
    from codegen.ctrlgen.verify import int_inputs, sanitizer_run, stack_inputs
    c, files = ctrl
    smp = envelope.samples(c.spec, c.tables, c.nominal_x, 500, seed=5)
    out = sanitizer_run(files, stack_inputs(c, int_inputs(c, smp)), np.arange(0, c.tables.move_ticks + 1, 7))
    assert "sanitized ok" in out


def test_float32_build_close(design_dir, ctrl):
    from codegen.ctrlgen import envelope
    from codegen.ctrlgen.emit import render_all
    from codegen.ctrlgen.generate import Options, build_controller
    from codegen.ctrlgen.verify import CController, build, float_law, int_inputs, stack_inputs
    c32 = build_controller(design_dir, Options(numeric="float32"))
    x = CController(*build(render_all(c32)))
    smp = envelope.samples(c32.spec, c32.tables, c32.nominal_x, 300, seed=4)
    u, _ = x.law_batch(stack_inputs(c32, int_inputs(c32, smp)))
    ref = float_law(c32, smp)
    rel = np.max(np.abs(u * 2.0 ** -c32.q_torque - ref)) / np.max(np.abs(ref))
    print("float32 max relative torque error", rel)
    assert rel < 1e-2


def test_cortex_m4_no_float(design_dir, tmp_path):
    from codegen.ctrlgen.emit import FIRMWARE_SOURCES
    out = tmp_path / "m4"
    assert main(["generate", str(design_dir), "--target", "cortex-m4", "--out", str(out), "--quiet"]) == 0
    assert (out / "Makefile").is_file()
    srcs = [out / n for n in os.listdir(out) if n.endswith(".h") or n in FIRMWARE_SOURCES]
    build = cbuild.cross_compile_cortex_m4(srcs)
    cbuild.check_no_float(build)
    print("cortex-m4 q31 controller text/data/bss:", build.text, build.data, build.bss)
    assert build.text > 0
