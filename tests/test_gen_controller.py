"""invctl generate / the generated controller: determinism, strict build, bit-exact C vs Python
integers, accuracy, state machine, saturation, sanitizer, bad input, Cortex-M4 (issue 3); the
sampled law at the design's control rate (mid-tick prediction and reference) and verify's
closed loop against the design's own sampled loop."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

from codegen.cli import main
from codegen.design.schema import DESIGN_SCHEMA_VERSION

from .c_macros import c_macros
from .fixture_designs import fixture_design

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def design_dir(tmp_path_factory):
    """The exact law of eq. (28) (tests/fixtures/design_exact: 6 periods at 2 kHz)."""
    return fixture_design(tmp_path_factory.mktemp("design_exact"), "design_exact", generate=False)


@pytest.fixture(scope="module")
def ctrl(design_dir):
    from codegen.ctrlgen.emit import render_all
    from codegen.ctrlgen.generate import Options, build_controller
    c = build_controller(design_dir, Options())
    return c, render_all(c)


@pytest.fixture(scope="module")
def cc(ctrl):
    from codegen.ctrlgen.verify import build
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
    assert "schema_version None" in capsys.readouterr().err
    (tmp_path / "design.json").write_text(json.dumps({"schema_version": DESIGN_SCHEMA_VERSION, "model": {}}))
    assert main(["generate", str(tmp_path)]) == 2
    assert "missing field" in capsys.readouterr().err
    (tmp_path / "design.json").write_text(json.dumps({"schema_version": DESIGN_SCHEMA_VERSION + 1, "model": {}}))
    assert main(["generate", str(tmp_path)]) == 2
    assert f"schema_version {DESIGN_SCHEMA_VERSION + 1}, this invctl reads {DESIGN_SCHEMA_VERSION}" in capsys.readouterr().err


def test_rate_is_the_designs(design_dir, tmp_path, capsys):
    d = json.loads((design_dir / "design.json").read_text())
    rate = d["control"]["rate_hz"]
    assert rate > 0 and d["control"]["substeps"] > 0
    assert main(["generate", str(design_dir), "--rate-hz", str(rate / 2), "--out", str(tmp_path / "x"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"{rate / 2:g} Hz" in err and f"{rate:g} Hz" in err and "redesign" in err
    cont = tmp_path / "cont"
    cont.mkdir()
    d["control"].update(rate_hz=0.0, substeps=0, sampling="continuous")
    (cont / "design.json").write_text(json.dumps(d))
    assert main(["generate", str(cont), "--quiet"]) == 2
    assert "continuous-time" in capsys.readouterr().err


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
    # values at mid-tick: the design's reference at (k + 1/2) T, to the formats' resolution
    tab = c.tables
    fp, fpd, fpdd = c.spec.reference.eval((k + 0.5) / tab.rate_hz)
    assert np.max(np.abs(p * 2.0 ** -tab.q_p - fp)) < 1e-7
    assert np.max(np.abs(pd * 2.0 ** -tab.q_pd - fpd)) < 1e-7
    assert np.max(np.abs(pdd * 2.0 ** -tab.q_pdd - fpdd)) < 1e-6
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


def test_law_uses_mid_tick_prediction(ctrl, cc):
    """The law's inputs are q, qd, qd_prev: moving qd_prev changes the torque like the float
    sampled law does (prediction qd + (qd - qd_prev) / 2), and the C step keeps qd_prev."""
    from codegen.ctrlgen import envelope
    from codegen.ctrlgen.verify import CController, float_law, int_inputs, python_law, stack_inputs
    c, _ = ctrl
    n = len(c.spec.q_start)
    names = list(c.program.inputs)
    assert names[2 * n:3 * n] == [nm + "_prev" for nm in names[n:2 * n]]
    assert [c.formats.q(c.program.inputs[nm]) for nm in names[2 * n:3 * n]] == c.sensor_q[n:]
    smp = envelope.samples(c.spec, c.tables, c.nominal_x, 200, seed=11)
    smp[names[2 * n]] = smp[names[2 * n]] + 0.02                      # phi1_dot_prev
    u_c, _ = CController(*cc).law_batch(stack_inputs(c, int_inputs(c, smp)))
    u_ref = float_law(c, smp)
    assert np.max(np.abs(u_c * 2.0 ** -c.q_torque - u_ref)) < 1e-5 * np.max(np.abs(u_ref))
    # two steps of the state machine against the integer model (qd_prev = first step's qd)
    x = CController(*cc)
    assert x.lib.ivc_ctrl_start(x.c) == 0
    sq = np.array(c.sensor_q)
    raw = np.floor(c.nominal_x[[40, 41]] * 2.0 ** sq + 0.5).astype(np.int64)
    u = [x.step(r[:n], r[n:])[0] for r in raw]
    run = {"raw": raw, "u": np.array(u)}
    from codegen.ctrlgen.verify import loop_inputs
    u_py, _ = python_law(c, loop_inputs(c, run))
    np.testing.assert_array_equal(u_py, np.array(u))


def _rest_raw(c, q):
    sq = np.array(c.sensor_q)
    x = np.concatenate([q, np.zeros(len(q))])
    return np.floor(x * 2.0 ** sq + 0.5).astype(np.int64)


def _internal_macro(files: dict[str, str], name: str) -> int:
    return c_macros(files["ivc_internal.h"])[name]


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
    # at the end pose IDLE's law (holding the start) is far from FAULT's torque: it faults again, no jump
    u2, st, fr, _ = x.step(raw[:n], raw[n:])
    assert st == 3 and fr in (4, 5, 6)
    dlim = [_internal_macro(ctrl[1], f"IVC_DU_LIMIT_{j}") for j in range(2)]
    assert np.all(np.abs(np.subtract(u2, u)) <= dlim)
    # at the start pose ENABLE returns to IDLE
    x = CController(*cc)
    raw = _rest_raw(c, c.spec.q_start)
    x.step(raw[:n], raw[n:])
    x.lib.ivc_ctrl_fault(x.c, 3)
    assert x.step(raw[:n], raw[n:])[1] == 3
    assert x.lib.ivc_ctrl_enable(x.c) == 0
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


def test_verify_closed_loop(ctrl):
    """verify on the default design: bit-exact, torque error, and the closed loop (C controller on
    the plant at the design's rate, move + hold) against the design's own sampled loop."""
    from codegen.ctrlgen.verify import verify
    c, files = ctrl
    res = verify(c, files, sanitize=False)
    cl = res["closed_loop"]
    print("verify:", json.dumps({k: v for k, v in res.items() if k != "closed_loop"}, sort_keys=True))
    print("closed loop:", json.dumps(cl, sort_keys=True))
    assert res["rate_hz"] == c.spec.rate_hz
    assert res["bit_exact_mismatches"] == 0 and res["bit_exact_detail"]["closed_loop_steps_compared"] == cl["ticks"]
    assert res["max_rel_error"] < 1e-4
    assert cl["max_path_error_m"] < 1e-4
    assert cl["deflection_vs_design_db"] <= 3.0
    assert abs(cl["float_sampled_loop"]["peak_beam_deflection_m"] / cl["design_peak_beam_deflection_m"] - 1) < 0.05
    assert cl["states"]["HOLD"] > 0 and cl["states"]["FAULT"] == 0
    assert res["ok"], res["checks"]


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


@pytest.mark.parametrize("skip_at", [5, 400])
def test_lost_sensor_ticks_are_bridged_up_to_the_gap_limit(ctrl, cc, skip_at):
    """One lost sensor tick (the E2E receiver's default tolerance) is bridged: no fault, the move clock
    keeps time, the backward difference spans the gap (ivc_prev_over_gap, whose Python twin gives the
    same law inputs bit for bit) and the torque stays next to the gap-free run's; two lost ticks or a
    repeated tick are WATCHDOG faults."""
    from codegen.ctrlgen.verify import CController, prev_over_gap
    c, _ = ctrl
    n = len(c.spec.q_start)
    traj = np.floor(c.nominal_x * 2.0 ** np.array(c.sensor_q) + 0.5).astype(np.int64)
    a, b = CController(*cc), CController(*cc)
    for x in (a, b):
        assert x.lib.ivc_ctrl_start(x.c) == 0
    for k in range(skip_at):
        ua = a.step(traj[k, :n], traj[k, n:], tick=k)
        ub = b.step(traj[k, :n], traj[k, n:], tick=k)
        assert ua == ub
    b.step(traj[skip_at, :n], traj[skip_at, n:], tick=skip_at)     # a sees nothing at tick skip_at
    k = skip_at + 1
    qd_prev = [prev_over_gap(traj[k, n + i], traj[k - 2, n + i], 2) for i in range(n)]
    u_gap, st, fr, fl = a.step(traj[k, :n], traj[k, n:], tick=k)
    u_ref, *_ = b.step(traj[k, :n], traj[k, n:], tick=k)
    assert (st, fr, fl) == (1, 0, 0) and int(a.c.lost_ticks) == 1 and int(a.c.k) == int(b.c.k)
    r, _ = a.ref_batch(np.array([k]))
    row = np.concatenate([traj[k, :n], traj[k, n:], qd_prev, r[0]])[None, :]
    u_law, _ = a.law_batch(row)
    assert tuple(u_law[0]) == u_gap
    assert np.max(np.abs(np.subtract(u_gap, u_ref))) * 2.0 ** -c.q_torque < 0.01
    k += 3                                                           # ticks k+1, k+2 lost: too long
    assert a.step(traj[k, :n], traj[k, n:], tick=k)[1:3] == (3, 1)
    b.step(traj[k, :n], traj[k, n:], tick=skip_at + 1)               # repeated tick
    assert (int(b.c.state), int(b.c.fault_reason)) == (3, 1)


def test_max_gap_ticks_option(design_dir, tmp_path, capsys):
    out = tmp_path / "c"
    assert main(["generate", str(design_dir), "--max-gap-ticks", "0", "--out", str(out)]) == 2
    assert "--max-gap-ticks" in capsys.readouterr().err and not out.exists()
    assert main(["generate", str(design_dir), "--max-gap-ticks", "4", "--out", str(out), "--quiet"]) == 0
    assert "#define IVC_MAX_GAP_TICKS 4u" in (out / "ivc_ctrl.h").read_text()
    assert json.loads((out / "generate.json").read_text())["options"]["max_gap_ticks"] == 4


@pytest.mark.parametrize("numeric", ["q31", "float32"])
@pytest.mark.parametrize("seed", range(3))
def test_corrupted_modal_coordinate_faults_on_the_torque_limit(design_dir, ctrl, numeric, seed):
    """Issue 9, finding 1: one CRC-valid sensor group with a corrupted modal coordinate made the float32
    exact law command -126.6 N m without a fault.  Now, both numerics: the controller faults with
    TORQUE_LIMIT (or TORQUE_RATE when the corruption is smaller), the command sent is one ramp step
    from the last good one, never beyond the limit, and FAULT then reaches the hold torque."""
    from codegen.ctrlgen.emit import render_all
    from codegen.ctrlgen.generate import Options, build_controller
    from codegen.ctrlgen.verify import CController, build
    c = ctrl[0] if numeric == "q31" else build_controller(design_dir, Options(numeric="float32"))
    files = ctrl[1] if numeric == "q31" else render_all(c)
    lim = np.array([_internal_macro(files, f"IVC_U_LIMIT_{j}") for j in range(2)])
    dlim = np.array([_internal_macro(files, f"IVC_DU_LIMIT_{j}") for j in range(2)])
    x = CController(*build(files))
    n = len(c.spec.q_start)
    rng = np.random.default_rng(seed)
    sq = np.array(c.sensor_q)
    traj = np.floor(c.nominal_x * 2.0 ** sq + 0.5).astype(np.int64)
    assert x.lib.ivc_ctrl_start(x.c) == 0
    k0 = int(rng.integers(20, c.tables.move_ticks - 20))
    seq = []
    for k in range(k0):
        u, st, fr, _ = x.step(traj[k, :n], traj[k, n:])
        assert (st, fr) == (1, 0)
        seq.append(u)
    bad = traj[k0].copy()
    m = int(rng.integers(2, n))                          # a modal coordinate
    # 30-90 % of the sensor word's range: the formats scale a coordinate to its envelope, so a quarter of the
    # range is a few mm on one design (a legal-looking torque step) and metres on another
    bad[m] += int(rng.choice([-1, 1]) * rng.uniform(0.3, 0.9) * 2**31)
    bad = np.clip(bad, -2**31 + 1, 2**31 - 2)
    u, st, fr, _ = x.step(bad[:n], bad[n:])
    assert st == 3 and fr in (4, 5, 6), fr             # SATURATION, TORQUE_LIMIT or TORQUE_RATE
    seq.append(u)
    for k in range(k0 + 1, k0 + 200):
        seq.append(x.step(traj[k, :n], traj[k, n:])[0])
    seq = np.array(seq)
    assert np.all(np.abs(seq) <= lim) and np.all(np.abs(np.diff(seq, axis=0)) <= dlim)
    np.testing.assert_array_equal(seq[-1], [int(x.c.safe_u[0]), int(x.c.safe_u[1])])
