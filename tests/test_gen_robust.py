"""invctl generate / verify of the robust structure (control.structure = "robust"): the C
controller on encoder counts (q31 and float32), bit-exact against the Python integer model,
torques against the kernel's feedforward + PID, the closed loop against the design's residual,
``verify --plant`` on a perturbed plant, and the IR's clamp op at and beyond its bounds."""
from __future__ import annotations

import json
import math
from fractions import Fraction

import numpy as np
import pytest

from codegen.cli import main

from .c_macros import c_macros
from .fixture_designs import fixture_design


@pytest.fixture(scope="module")
def design_dir(tmp_path_factory):
    """tests/fixtures/design_robust: the preset's robust structure on a 6-period move (2 kHz)."""
    return fixture_design(tmp_path_factory.mktemp("design_robust"), "design_robust", generate=False)


@pytest.fixture(scope="module")
def generated(design_dir):
    assert main(["generate", str(design_dir), "--quiet"]) == 0
    return design_dir / "c"


@pytest.fixture(scope="module")
def verified(design_dir, generated):
    rc = main(["verify", str(design_dir), "--no-mismatch", "--quiet"])
    res = json.loads((design_dir / "verify.json").read_text())
    return rc, res


def test_generate_q31_and_float32(design_dir, generated, tmp_path):
    h = (generated / "ivc_ctrl.h").read_text()
    assert "typedef struct { int32_t enc[IVC_N_JOINTS]; uint32_t tick; } ivc_sensors_t;" in h
    assert "int32_t enc_prev[IVC_N_JOINTS];" in h and "int32_t z[IVC_N_Z];" in h
    assert "#define IVC_N_Z 5" in h and "IVC_M_Q_SHIFT" in h and "IVC_R_Q_SHIFT" in h
    assert "IVC_SENSOR_Q_SHIFT_Q" not in h
    law = (generated / "ivc_law.c").read_text()
    assert "float" not in law.split("#include", 1)[1]          # no float in the q31 build
    assert "clamp=3" in law                                      # two integrators and the payload estimate
    gj = json.loads((generated / "generate.json").read_text())
    assert gj["structure"] == "robust"
    f32 = tmp_path / "f32"
    assert main(["generate", str(design_dir), "--numeric", "float32", "--out", str(f32), "--quiet"]) == 0
    # both builds compile strictly (-Wall -Wextra -Werror -pedantic, C99) through cffi
    from codegen.ctrlgen.verify import build
    from codegen.ctrlgen.verify_robust import RobustCController
    for d in (generated, f32):
        files = {p.name: p.read_text() for p in d.iterdir() if p.suffix in (".c", ".h")}
        ffi, lib = build(files)
        cc = RobustCController(ffi, lib)
        assert lib.ivc_ctrl_start(cc.c) == 0
        _, state, fault, _ = cc.step([2**31 - 1, 0])
        assert (state, fault) == (3, 2)    # FAULT, BAD_INPUT on a saturated encoder value


def test_bit_exact_and_accuracy(verified):
    _, res = verified
    assert res["structure"] == "robust"
    assert res["bit_exact_mismatches"] == 0, res["bit_exact_detail"]
    assert res["bit_exact_detail"]["closed_loop_steps_compared"] == res["closed_loop"]["ticks"]
    assert res["saturated_random_states"] == 0
    assert res["max_rel_error"] < 1e-4 and res["max_abs_error_nm"] < 1e-4
    assert res["max_abs_integrator_error_nm"] < 1e-6
    assert res["max_abs_payload_estimate_error_kg"] < 1e-6
    assert res["sanitizer"].startswith("sanitized ok")


def test_closed_loop_unfaulted_within_3db(verified):
    rc, res = verified
    cl = res["closed_loop"]
    assert cl["states"]["FAULT"] == 0 and cl["states"]["HOLD"] > 0
    assert abs(cl["deflection_vs_design_db"]) <= 3.0
    assert res["checks"]["closed_loop_deflection_within_3db_of_design"]
    assert rc == (0 if res["ok"] else 1)
    assert res["ok"], res["checks"]


def test_verify_plant_passes_through_cli(design_dir, generated, capsys):
    rc = main(["verify", str(design_dir), "--plant", "stiffness_scale=1.2,payload_scale=0.5,damping_scale=2,delay_ticks=2",
               "--quiet"])
    out = capsys.readouterr().out
    res = json.loads((design_dir / "verify_plant.json").read_text())
    r = res["plant"]
    assert rc == 0, out
    assert not r["faulted"] and not r["saturation_flag"] and r["final_position_error_m"] <= 1e-4
    assert (r["stiffness_scale"], r["payload_scale"], r["damping_scale"], r["delay_ticks"]) == (1.2, 0.5, 2.0, 2)
    # computed torque on the same plant and loop, and the controller's dB below it: the mismatch grid's
    # row for this plant carries the same computed-torque figure
    ct = r["computed_torque_peak_beam_deflection_m"]
    assert r["below_computed_torque_db"] == pytest.approx(20 * math.log10(ct / r["peak_beam_deflection_m"]))
    assert f"{r['below_computed_torque_db']:.1f} dB below it" in out
    from codegen.ctrlgen.generate import Options, build_controller
    from codegen.ctrlgen.plants import parse_plant
    from codegen.ctrlgen.verify_robust import computed_torque_peaks
    c = build_controller(design_dir, Options())
    assert computed_torque_peaks(c, [parse_plant("stiffness_scale=1.2,payload_scale=0.5,damping_scale=2,delay_ticks=2")]) == [ct]


def test_verify_plant_heavy_payload_arrives(design_dir, generated, capsys):
    """+50 % payload, 10 % stiffer, a tick of delay (the issue's HIL plant) on this 6-period move:
    unfaulted, the rigid endpoint within 1e-4 m from 1 s after arrival, exit 0. (A plain PID left
    2.6e-4 m: its integrator lags the payload's gravity along a 5 s move; the payload transfer
    follows it.)"""
    rc = main(["verify", str(design_dir), "--plant", "stiffness_scale=1.1,payload_scale=1.5,delay_ticks=1", "--quiet"])
    r = json.loads((design_dir / "verify_plant.json").read_text())["plant"]
    assert not r["faulted"] and not r["saturation_flag"] and r["stable"]
    assert r["final_position_error_m"] <= 1e-4
    assert rc == 0


def test_verify_corner_plant_matches_the_designs_servo_check(design_dir, generated):
    """The design chose its servo bandwidth on design.json's servo_check corners (the design's loop in
    Python); the C on one of them, in verify's loop, ends where that check said (within 20 % and 0.2 %
    of the bound for the C's own rounding)."""
    d = json.loads((design_dir / "design.json").read_text())["servo_check"]
    row = next(c for c in d["corners"] if (c["stiffness_scale"], c["payload_scale"]) == (0.8, 1.5))
    spec = f"stiffness_scale=0.8,payload_scale=1.5,damping_scale={row['damping_scale']:g},delay_ticks={row['delay_ticks']}"
    assert main(["verify", str(design_dir), "--plant", spec, "--quiet"]) == 0
    r = json.loads((design_dir / "verify_plant.json").read_text())["plant"]
    assert r["final_position_error_m"] == pytest.approx(row["final_position_error_m"], rel=0.2, abs=2e-7)


@pytest.mark.parametrize("text, key", [("stiffness=1.1", "stiffness"), ("payload_scale=abc", "payload_scale"),
                                       ("delay_ticks=1.5", "delay_ticks"), ("delay_ticks=99", "delay_ticks"),
                                       ("damping_scale=0", "damping_scale"), ("seed=-1", "seed"),
                                       ("encoder_counts_per_rev=4", "encoder_counts_per_rev")])
def test_bad_plant_rejected_naming_key(design_dir, text, key, capsys):
    out = design_dir / "verify_plant.json"
    if out.exists():
        out.unlink()
    assert main(["verify", str(design_dir), "--plant", text]) == 2
    err = capsys.readouterr().err
    assert key in err and "--plant" in err
    assert not out.exists()


def test_mismatch_grid_has_every_corner_and_the_nominal():
    from codegen.ctrlgen.plants import CORNERS, PlantSpec, grid
    import itertools
    g = grid()
    for v in itertools.product(*CORNERS.values()):
        assert PlantSpec(*v) in g
    assert PlantSpec() in g
    assert len(set(g)) == len(g)
    assert len(grid(full=True)) == 135


def test_clamp_op_bit_exact_at_and_beyond_bounds():
    from codegen.fixedpoint import evaluate, formats, ranges
    from codegen.fixedpoint.cverify import CProgram
    from codegen.fixedpoint.ir import Program
    prog = Program()
    x = prog.input("x")
    y = prog.input("y")
    lo, hi = Fraction(-3, 2), Fraction(7, 3)          # 7/3 is not representable: rounded inwards
    prog.output("c", (x + y * Fraction(1, 3)).clamp(lo, hi))
    prog.output("d", x.clamp(-1, 1) * y)
    rng = np.random.default_rng(0)
    smp = {"x": rng.uniform(-4, 4, 4000), "y": rng.uniform(-2, 2, 4000)}
    fmt = ranges.analyze(prog, smp)
    qx = fmt.q(prog.inputs["x"])
    qi = evaluate.quantize_inputs(prog, fmt, smp)
    # exactly at, one LSB inside and beyond both bounds of the first clamp (y = 0)
    edge = np.array([float(lo), float(hi), float(lo) - 2.0**-qx, float(hi) + 2.0**-qx, float(lo) + 2.0**-qx,
                     float(hi) - 2.0**-qx, -4.0, 4.0])
    qi["x"] = np.concatenate([qi["x"], evaluate.quantize(edge, qx)])
    qi["y"] = np.concatenate([qi["y"], np.zeros(len(edge), np.int64)])
    py, pf = evaluate.eval_int(prog, fmt, qi)
    c, cf = CProgram(prog, fmt, name="ivc_clamp_test").run_fixed(qi)
    for k in prog.outputs:
        np.testing.assert_array_equal(c[k], py[k], err_msg=k)
    np.testing.assert_array_equal(cf, pf)
    qc = fmt.q(prog.outputs["c"])
    lo_i, hi_i = formats.clamp_bounds((lo, hi), qc)
    assert py["c"].min() == lo_i and py["c"].max() == hi_i           # both bounds are reached
    assert lo_i * 2.0**-qc >= float(lo) and hi_i * 2.0**-qc <= float(hi)
    assert not pf.any()                                              # the clamp never flags
    # float semantics: np.clip, and the float32 printer agrees
    fl = evaluate.eval_float(prog, smp)
    assert np.all(fl["c"] <= float(hi)) and np.all(fl["c"] >= float(lo))
    f32 = CProgram(prog, fmt, name="ivc_clamp_test").run_float32(smp)
    np.testing.assert_allclose(f32["c"], fl["c"], atol=1e-5)


def test_generate_harmonic_sets(design_dir, generated, tmp_path, capsys):
    """--harmonics: auto takes robust.harmonics where the design has them (design --robust), the
    tables then carry those amplitudes and generate.json records the set; asking for a robust
    set that is not there is refused before anything is written."""
    import shutil
    from codegen.ctrlgen.spec import load_spec
    d = json.loads((design_dir / "design.json").read_text())
    no_robust = tmp_path / "c_missing"
    assert main(["generate", str(design_dir), "--harmonics", "robust", "--out", str(no_robust), "--quiet"]) == 2
    assert "robust.harmonics" in capsys.readouterr().err and not no_robust.exists()
    # a design with a robust set: the nominal amplitudes, halved and with one sign flipped
    rob = [dict(h, amplitudes=[-0.5 * a for a in h["amplitudes"]]) for h in d["harmonics"]]
    d["robust"] = {"harmonics": rob, "nominal_peak_beam_deflection_m": 1.25e-7}
    alt = tmp_path / "design"
    alt.mkdir()
    (alt / "design.json").write_text(json.dumps(d))
    s = load_spec(alt, "auto")
    assert s.harmonic_set == "robust" and s.design_peak_beam_deflection_m == 1.25e-7
    assert [h.amplitudes for h in s.harmonics] == [tuple(h["amplitudes"]) for h in rob]
    assert load_spec(alt, "nominal").harmonics == load_spec(design_dir).harmonics
    tables = {}
    for which in ("auto", "nominal"):
        out = tmp_path / f"c_{which}"
        assert main(["generate", str(alt), "--harmonics", which, "--out", str(out), "--quiet"]) == 0
        tables[which] = (out / "ivc_tables.c").read_text()
        opts = json.loads((out / "generate.json").read_text())["options"]
        assert opts["harmonics"] == ("robust" if which == "auto" else "nominal")
    assert tables["auto"] != tables["nominal"]
    def body(text: str) -> str:         # the banner names the design's hash, which differs
        return text[text.index("*/"):]
    assert body(tables["nominal"]) == body((generated / "ivc_tables.c").read_text())
    shutil.rmtree(alt)


def test_lost_sensor_tick_bridged_bit_exact(design_dir, generated):
    """The robust controller over one lost encoder tick: no fault, the velocity's backward difference spans
    the gap (the law inputs from verify.prev_over_gap reproduce the C's torque and states bit for bit),
    the torque stays next to the gap-free run's; two lost ticks: WATCHDOG."""
    from codegen.ctrlgen import robust
    from codegen.ctrlgen.verify import build, prev_over_gap
    from codegen.ctrlgen.verify_robust import RobustCController
    files = {p.name: p.read_text() for p in generated.iterdir() if p.suffix in (".c", ".h")}
    ffi, lib = build(files)
    spec = json.loads((design_dir / "design.json").read_text())
    cpr = spec["control"]["encoder_counts_per_rev"]
    from codegen.ctrlgen.generate import Options, build_controller
    c = build_controller(design_dir, Options())
    enc = robust.joint_counts(c.nominal_x, cpr).astype(np.int64)
    a, b = RobustCController(ffi, lib), RobustCController(ffi, lib)
    for x in (a, b):
        assert lib.ivc_ctrl_start(x.c) == 0
    skip = 300
    for k in range(skip):
        assert a.step(enc[k], tick=k) == b.step(enc[k], tick=k)
    b.step(enc[skip], tick=skip)
    k = skip + 1
    z_before = a.z
    prev = [prev_over_gap(enc[k, j], enc[k - 2, j], 2) for j in range(2)]
    u_gap, st, fr, fl = a.step(enc[k], tick=k)
    u_ref, *_ = b.step(enc[k], tick=k)
    assert (st, fr, fl) == (1, 0, 0) and int(a.c.lost_ticks) == 1
    r, _ = a.ref_batch(np.array([k]))
    row = np.concatenate([enc[k], prev, z_before, r[0]])[None, :]
    out, _ = a.law_batch(row)
    assert tuple(out[0, :2]) == u_gap and tuple(out[0, 2:]) == a.z
    assert np.max(np.abs(np.subtract(u_gap, u_ref))) * 2.0 ** -c.q_torque < 0.01
    assert a.step(enc[k + 3], tick=k + 3)[1:3] == (3, 1)


@pytest.fixture(scope="module")
def both_numerics(design_dir, generated, tmp_path_factory):
    """The q31 and the float32 build of the robust controller (cffi), with their limits."""
    from codegen.ctrlgen.verify import build
    f32 = tmp_path_factory.mktemp("f32_limits") / "c"
    assert main(["generate", str(design_dir), "--numeric", "float32", "--out", str(f32), "--quiet"]) == 0
    out = {}
    for name, d in (("q31", generated), ("float32", f32)):
        files = {p.name: p.read_text() for p in d.iterdir() if p.suffix in (".c", ".h")}
        out[name] = (build(files), {**c_macros(files["ivc_internal.h"]), **c_macros(files["ivc_ctrl.h"])}, d)
    return out


def _nominal_counts(design_dir):
    from codegen.ctrlgen import robust
    from codegen.ctrlgen.generate import Options, build_controller
    c = build_controller(design_dir, Options())
    cpr = json.loads((design_dir / "design.json").read_text())["control"]["encoder_counts_per_rev"]
    return c, robust.joint_counts(c.nominal_x, cpr).astype(np.int64)


@pytest.fixture(scope="module")
def limited(design_dir, both_numerics, tmp_path_factory):
    """Both numerics generated with limits that trip before the plausibility check does: a torque limit
    2 % above the largest holding torque on the path (the move's own torque passes it), and a rate
    limit that a jump of half IVC_PLAUS_STEP counts exceeds 2x (P + D of one tick)."""
    from codegen.ctrlgen.verify import build
    c, _ = _nominal_counts(design_dir)
    _, mac, _ = both_numerics["q31"]
    sv, rate = c.spec.servo, c.opts.rate_hz
    lsb = 2 * np.pi / c.spec.encoder_counts_per_rev
    hold = np.max(np.abs(np.array(c.poses.u_hold)), axis=0)
    du = [0.5 * mac[f"IVC_PLAUS_STEP_{j}"] * (sv.kp[j] + sv.kd[j] * rate) * lsb / 2 * rate for j in range(2)]
    out = {}
    for kind, arg in (("limit", ["--torque-limit", ",".join(f"{1.02 * v:.6g}" for v in hold)]),
                      ("rate", ["--torque-rate-limit", ",".join(f"{v:.6g}" for v in du)])):
        for numeric in ("q31", "float32"):
            d = tmp_path_factory.mktemp(f"lim_{kind}_{numeric}") / "c"
            assert main(["generate", str(design_dir), "--numeric", numeric, "--out", str(d), *arg, "--quiet"]) == 0
            files = {p.name: p.read_text() for p in d.iterdir() if p.suffix in (".c", ".h")}
            out[kind, numeric] = (build(files), {**c_macros(files["ivc_internal.h"]), **c_macros(files["ivc_ctrl.h"])})
    return out


def _assert_fault_ramp(x, seq: list, enc, k0: int, mac, c) -> None:
    """After a fault at tick k0 - 1: FAULT's commands ramp from the last sent one to the hold torque of
    the pose measured last before the fault (pose table's nearest entry), one step limit per tick at
    most, never beyond the torque limit, and only approach it."""
    lim = np.array([mac["IVC_U_LIMIT_0"], mac["IVC_U_LIMIT_1"]])
    dlim = np.array([mac["IVC_DU_LIMIT_0"], mac["IVC_DU_LIMIT_1"]])
    safe = np.array([int(x.c.safe_u[0]), int(x.c.safe_u[1])])
    pt = c.poses
    near = int(np.argmin(np.abs(np.array(pt.enc) - enc[k0 - 2]).sum(axis=1)))
    np.testing.assert_array_equal(safe, c.quantize_torque(np.array(pt.u_hold[near])))
    for k in range(k0, k0 + 400):
        u, st, _, _ = x.step(enc[k], tick=k)
        assert st == 3
        seq.append(u)
    seq = np.array(seq)
    assert np.all(np.abs(np.diff(seq, axis=0)) <= dlim)        # no jump, from the last good command on
    assert np.all(np.abs(seq) <= lim)
    np.testing.assert_array_equal(seq[-1], safe)               # the ramp arrives at the safe torque
    dist = np.abs(seq - safe).max(axis=1)
    assert np.all(np.diff(dist) <= 0)                          # and only approaches it


@pytest.mark.parametrize("numeric", ["q31", "float32"])
@pytest.mark.parametrize("case, seed", [("rate", 0), ("rate", 1), ("limit", 0), ("jump", 0), ("jump", 1)])
def test_limits_and_plausibility_fault_and_fault_ramps_to_the_safe_torque(design_dir, both_numerics, limited,
                                                                          numeric, case, seed):
    """Issue 9, finding 1 (no torque limit, no input plausibility: a corrupted input commanded
    -126.6 N m): the generated controller, both numerics, faults TORQUE_RATE on a step beyond the
    per-tick limit (an encoder jump of half IVC_PLAUS_STEP with a low rate limit), TORQUE_LIMIT on a
    command beyond the torque limit (the move itself against a limit 2 % above the holding torques)
    and IMPLAUSIBLE on encoder counts that move more than IVC_PLAUS_STEP per tick (default limits);
    the offending command is never sent, and FAULT ramps from the previous command to the hold torque
    of the measured pose (finding 2: the nearer end's was chosen after the reference had moved on)
    by at most one step per tick.  The design's own loop never touches the default limits."""
    from codegen.ctrlgen.verify_robust import RobustCController
    if case == "jump":
        (ffi, lib), mac, _ = both_numerics[numeric]
    else:
        (ffi, lib), mac = limited[case, numeric]
    lim = np.array([mac["IVC_U_LIMIT_0"], mac["IVC_U_LIMIT_1"]])
    dlim = np.array([mac["IVC_DU_LIMIT_0"], mac["IVC_DU_LIMIT_1"]])
    c, enc = _nominal_counts(design_dir)
    rng = np.random.default_rng(seed)
    x = RobustCController(ffi, lib)
    assert lib.ivc_ctrl_start(x.c) == 0
    k_fault = int(rng.integers(50, c.tables.move_ticks - 50)) if case != "limit" else c.tables.move_ticks
    seq = []
    for k in range(k_fault):
        u, st, fr, _ = x.step(enc[k], tick=k)
        if case == "limit" and st == 3:
            assert fr == 5, fr                                     # TORQUE_LIMIT, during the move
            assert 0 < k < c.tables.move_ticks
            _assert_fault_ramp(x, seq[-1:] + [u], enc, k + 1, mac, c)
            return
        assert (st, fr) == (1, 0) and np.all(np.abs(u) <= lim)
        if seq:
            assert np.all(np.abs(np.subtract(u, seq[-1])) <= dlim), k
        seq.append(u)
    assert case != "limit", "the move never reached a torque limit 2 % above the holding torques"
    ok_p = int(x.c.p)
    j = int(rng.integers(0, 2))
    bad = enc[k_fault].copy()
    step = mac[f"IVC_PLAUS_STEP_{j}"]
    bad[j] += (step // 2 if case == "rate" else 3 * step) * (1 if rng.random() < 0.5 else -1)
    u, st, fr, _ = x.step(bad, tick=k_fault)
    assert st == 3 and fr == {"rate": 6, "jump": 7}[case], (st, fr)
    assert int(x.c.p) == ok_p                                  # the last accepted reference stays
    _assert_fault_ramp(x, seq[-1:] + [u], enc, k_fault + 1, mac, c)


@pytest.mark.parametrize("numeric", ["q31", "float32"])
def test_first_measurement_off_the_path_is_implausible(design_dir, both_numerics, numeric):
    """Counts farther than IVC_PLAUS_OFF from the path (no previous measurement to compare a step
    with): IMPLAUSIBLE, and the command is the safe torque, not the law's."""
    from codegen.ctrlgen.verify_robust import RobustCController
    (ffi, lib), mac, _ = both_numerics[numeric]
    c, enc = _nominal_counts(design_dir)
    # off the path: along the normal of the path's first segment in encoder counts (a shift of one
    # joint alone may land on the path elsewhere, which is plausible)
    pt = c.poses
    d = np.subtract(pt.enc[1], pt.enc[0]).astype(float)
    normal = np.array([-d[1], d[0]]) / np.hypot(*d)
    j = int(np.argmax(np.abs(normal)))
    for sign in (1, -1):
        x = RobustCController(ffi, lib)
        bad = enc[0] + np.round(sign * normal * 2.0 * mac[f"IVC_PLAUS_OFF_{j}"] / abs(normal[j])).astype(np.int64)
        u, st, fr, _ = x.step(bad, tick=0)
        assert (st, fr) == (3, 7)
        assert list(u) == [int(x.c.safe_u[0]), int(x.c.safe_u[1])]
        y = RobustCController(ffi, lib)
        ok = enc[0] + np.round(sign * normal * 0.02 * mac[f"IVC_PLAUS_OFF_{j}"] / abs(normal[j])).astype(np.int64)
        assert y.step(ok, tick=0)[1:3] == (0, 0)


@pytest.mark.parametrize("numeric", ["q31", "float32"])
@pytest.mark.parametrize("plant", ["nominal", "stiffness_scale=0.9,payload_scale=1.2,delay_ticks=1",
                                   "stiffness_scale=1.1,payload_scale=0.8,damping_scale=0.5"])
def test_move_fault_enable_move_back(design_dir, both_numerics, numeric, plant):
    """Issue 9, finding 2: ENABLE out of FAULT at the end pose re-faulted with the start pose's torque
    (q31) or jumped 9.7 N m (float32), and no second move was possible.  Now, on the plant (nominal
    and mismatched, the C through cffi): a move, a fault in the hold, FAULT's ramp to the hold torque
    of the measured pose, ENABLE (holds where the arm is, bumpless: the same torque on the next
    step), START (the move back), and the arm arrives at the path's start; no command steps by more
    than the rate limit anywhere in the sequence."""
    from codegen.ctrlgen.plants import END_ERROR_BOUND_M, PlantSpec, parse_plant
    from codegen.ctrlgen.verify_robust import closed_loop, max_tip_distance, sequence_schedule
    (ffi, lib), mac, _ = both_numerics[numeric]
    c, _ = _nominal_counts(design_dir)
    rate = c.opts.rate_hz
    controls, ticks, at = sequence_schedule(c)
    ps = parse_plant(plant) if plant != "nominal" else PlantSpec()
    run = closed_loop(c, (ffi, lib), ps, ticks=ticks, controls=controls)
    assert not run["diverged"] and len(run["u"]) == ticks
    assert [r for _, _, r in run["control_returns"]] == [0, 0, 0, 0], run["control_returns"]
    st = run["states"]
    changes = [int(st[0])] + [int(v) for a, v in zip(st, st[1:]) if v != a]
    assert changes == [1, 2, 3, 2, 1, 2], changes          # MOVE HOLD FAULT HOLD(enable at the end) MOVE HOLD
    u = run["u"].astype(np.int64)
    dlim = np.array([mac["IVC_DU_LIMIT_0"], mac["IVC_DU_LIMIT_1"]])
    lim = np.array([mac["IVC_U_LIMIT_0"], mac["IVC_U_LIMIT_1"]])
    assert np.all(np.abs(np.diff(u, axis=0)) <= dlim) and np.all(np.abs(u) <= lim)
    # bumpless: the first command after ENABLE is FAULT's last one
    np.testing.assert_array_equal(u[at["enable"]], u[at["enable"] - 1])
    model, pp = run["model"], run["plant_params"]
    n = model.n
    start = c.spec.path.eval(0.0)[0]
    settled = run["x"][at["start_back"] + c.tables.move_ticks + int(1.0 * rate):, :n]
    err = max_tip_distance(model, pp, settled[::20], start)
    assert err <= END_ERROR_BOUND_M, err


def test_enable_is_refused_without_a_pose_or_off_the_path(design_dir, both_numerics):
    """ENABLE answers 2 before any measurement and 3 with the arm farther than IVC_POSE_TOL off the
    path (the controller stays in FAULT, its ramp unchanged); a fault in the middle of the move
    enables to IDLE there, where START is refused (2: not an end of the path) and the hold keeps
    the torque continuous."""
    from codegen.ctrlgen.verify_robust import RobustCController
    (ffi, lib), mac, _ = both_numerics["q31"]
    dlim = np.array([mac["IVC_DU_LIMIT_0"], mac["IVC_DU_LIMIT_1"]])
    tol = np.array([mac["IVC_POSE_TOL_0"], mac["IVC_POSE_TOL_1"]])
    c, enc = _nominal_counts(design_dir)
    x = RobustCController(ffi, lib)
    lib.ivc_ctrl_fault(x.c, 3)
    assert lib.ivc_ctrl_enable(x.c) == 2 and x.c.state == 3
    off = enc[0] + 3 * tol
    x.step(off, tick=0)
    assert lib.ivc_ctrl_enable(x.c) == 3 and x.c.state == 3
    assert lib.ivc_ctrl_enable(x.c) == 3
    # mid-move fault: enable holds there
    y = RobustCController(ffi, lib)
    assert lib.ivc_ctrl_start(y.c) == 0
    k_f = c.tables.move_ticks // 2
    seq = []
    for k in range(k_f):
        seq.append(y.step(enc[k], tick=k)[0])
    lib.ivc_ctrl_fault(y.c, 3)
    for k in range(k_f, k_f + 30):
        seq.append(y.step(enc[k_f], tick=k)[0])
    assert lib.ivc_ctrl_enable(y.c) == 0 and y.c.state == 0
    assert 0 < y.c.p_hold < mac["IVC_REF_SPAN"]
    assert lib.ivc_ctrl_start(y.c) == 2
    for k in range(k_f + 30, k_f + 60):
        u, st, fr, _ = y.step(enc[k_f], tick=k)
        assert (st, fr) == (0, 0)
        seq.append(u)
    assert np.all(np.abs(np.diff(np.array(seq), axis=0)) <= dlim)
    assert seq[k_f + 30] == seq[k_f + 29]


def test_a_design_with_strain_gauges_is_refused_by_generate(design_dir, tmp_path, capsys):
    """[sensors] strain = true is modelled in the design loop only (control.strain in design.json): the
    C and its sensor frame carry encoders, so generate names the field and writes nothing."""
    import shutil
    d = tmp_path / "strained"
    shutil.copytree(design_dir, d, ignore=shutil.ignore_patterns("c", "verify*.json", "generate.json"))
    j = json.loads((d / "design.json").read_text())
    j["control"]["strain"] = {"gauge_offset_m": 0.005, "lsb": 1e-9, "noise_rms": 5e-8, "rate_gain": [20.0, 20.0],
                              "rows": [[0.0] * 8, [0.0] * 8]}
    (d / "design.json").write_text(json.dumps(j))
    assert main(["generate", str(d), "--quiet"]) != 0
    assert "control.strain" in capsys.readouterr().err
    assert not (d / "c").exists()


@pytest.mark.parametrize("numeric", ["q31", "float32"])
def test_batched_closed_loop_is_each_plant_alone(design_dir, both_numerics, numeric):
    """verify's mismatch grid steps all its plants together (ivc_hook_step_many, one batched kernel
    call per tick); each plant's run must be the one it has alone: different delays (the command
    FIFO), encoder resolutions and seeds (offsets), stiffness, payload, damping and run lengths in
    one batch."""
    from codegen.ctrlgen.plants import parse_plant
    from codegen.ctrlgen.verify_robust import closed_loop, closed_loop_many
    (ffi, lib), _, _ = both_numerics[numeric]
    c, _ = _nominal_counts(design_dir)
    plants = [parse_plant(t) for t in ("stiffness_scale=1.0", "stiffness_scale=1.2,payload_scale=0.5,delay_ticks=2",
                                       "damping_scale=0.5,delay_ticks=1,encoder_counts_per_rev=65536,seed=4",
                                       "payload_scale=1.5,damping_scale=2,seed=9")]
    ticks = [1500, 1200, 1500, 900]
    many = closed_loop_many(c, (ffi, lib), plants, ticks)
    for ps, n, got in zip(plants, ticks, many):
        alone = closed_loop(c, (ffi, lib), ps, ticks=n)
        assert len(got["u"]) == n and got["diverged"] == alone["diverged"]
        for key in ("t", "x", "raw", "u", "states", "flags", "z_before", "z_after"):
            assert np.array_equal(got[key], alone[key], equal_nan=True), (ps, key)


@pytest.mark.parametrize("fixture", ["design_robust", "design_small"])
def test_float32_build_resolves_a_fine_encoder(fixture, tmp_path):
    """The float32 build computes the joint errors and the integrators in fixed point
    (robust.float32_fixed_values): float32 carries a joint angle near 1 rad to 1.2e-7 rad, 16 counts
    of a 24-bit motor encoder through the 1:50 gear, and an integrator to 2^-24 of itself. With that
    encoder (the preset's) on the fixtures' configs (2 kHz / 6 periods, 1 kHz / 4 periods), designed
    here: the float32 C's closed loop lands within verify's 3 dB of the design and its torques within
    1e-6 of their range of the float64 law. Measured on four configs: -1.3 to +2.0 dB and 1.4-1.7e-7;
    before, +8.9 to +12.9 dB and 2.3-8.9e-5."""
    from .fixture_designs import FIXTURES
    cfg = tmp_path / "c.toml"
    cfg.write_text((FIXTURES / fixture / "config.toml").read_text() + "\n[sensors]\nencoder_counts_per_rev = 838860800\n")
    d = tmp_path / "d"
    assert main(["design", "--config", str(cfg), "--out", str(d), "--quiet"]) == 0
    assert main(["generate", str(d), "--numeric", "float32", "--quiet"]) == 0
    law = (d / "c" / "ivc_law.c").read_text()
    assert "z_next[0] = x" in law and "z_next[3] = x" in law        # the integrator's state in fixed point
    assert "u[0] = ivc_f32_to_fixed(t" in law                        # the torque from float32
    main(["verify", str(d), "--no-mismatch", "--quiet"])
    res = json.loads((d / "verify.json").read_text())
    assert res["checks"]["closed_loop_deflection_within_3db_of_design"], res["closed_loop"]
    assert res["max_rel_error"] < 1e-6, res["max_rel_error"]
    # one IR, two backends: the integrators (z0, z1) and the payload estimate (z2) of the float32 build are
    # the q31 integer model's on envelope states but for the payload regressor Y, which the float32 build
    # takes from its float32 feedforward, rounded into Y's q31 format (preset: at most 3 / 2 / 1 LSB, 97-99 %
    # of the states to the bit)
    from codegen.ctrlgen import robust
    from codegen.ctrlgen.emit import render_all
    from codegen.ctrlgen.generate import Options, build_controller
    from codegen.ctrlgen.verify import build
    from codegen.ctrlgen.verify_robust import RobustCController, python_law
    from codegen.fixedpoint import evaluate
    c = build_controller(d, Options(numeric="float32"))
    smp = robust.samples(c.spec, c.tables, c.nominal_x, 3000, seed=5)
    qi = evaluate.quantize_inputs(c.program, c.formats, smp)
    u_c, _ = RobustCController(*build(render_all(c))).law_batch(np.stack([qi[nm] for nm in robust.INPUTS], axis=1))
    u_py, _ = python_law(c, qi)
    dz = np.abs(u_c[:, [2, 3, 4]] - u_py[:, [2, 3, 4]])
    assert dz.max() <= 6, dz.max(axis=0)
    assert np.mean(dz == 0) > 0.9, np.mean(dz == 0, axis=0)
