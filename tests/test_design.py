"""The done-when figures of issue 2 on the default preset, and the CLI output."""
import json
import subprocess
import sys

import numpy as np
import pytest

# the session fixture design_result (conftest.py) is designed once: this module and its other user share a worker
pytestmark = pytest.mark.xdist_group("preset_exact_design")


def test_design_meets_targets(design_result):
    s = design_result.summary
    nf = s["natural_frequency_hz"]
    assert 4.25 <= nf["psd"] <= 4.33 and 4.25 <= nf["eigen"] <= 4.33
    assert nf["relative_difference"] < 0.01
    assert s["attenuation_db"] >= 40
    assert s["torque_change_ratio"] <= 0.05
    assert s["invariance_error"]["p_end"] < 1e-9 and s["invariance_error"]["pdot_end"] < 1e-9
    counts = [h["periods"] for h in s["harmonics"]]
    assert counts == [16, 8, 40]
    for m in ("computed_torque", "invariant", "zv", "zvd"):
        assert set(s["residual"][m]) >= {"peak_beam_deflection_m", "peak_torque_ripple_nm", "max_torque_nm", "duration_s"}
    # shaped moves are longer by the shaper's duration
    f = nf["psd"]
    assert abs(s["residual"]["zvd"]["duration_s"] - s["move"]["duration_s"] - 1 / f) < 1e-3
    scales = {(r["stiffness_scale"], r["method"]) for r in s["robustness"]}
    assert {(k, "invariant") for k in (0.8, 0.9, 1.1, 1.2)} <= scales
    # finite differences: at least one simulation per amplitude plus the base point
    assert s["optimizer"]["simulations"] >= sum(counts) + 1


def test_smooth_basis_has_smaller_torque_steps(preset, design_result):
    from dataclasses import replace
    from codegen.design.pipeline import design
    cfg = replace(preset, harmonics=replace(preset.harmonics, basis="smooth"),
                  evaluation=replace(preset.evaluation, stiffness_scales=(), shapers=()))
    r = design(cfg)
    assert r.summary["attenuation_db"] >= 40
    assert r.summary["invariance_error"]["p_end"] < 1e-9
    # the paper's basis jumps in acceleration at every period boundary, the smooth one is zero there: the
    # harmonics' own torque (invariant minus computed torque) steps less between records (preset: 0.0050
    # against 0.0063 N m) and not at all at t = 0+ (1.6e-6 against 1.3e-4 N m)
    def harmonic_steps(res):
        du = np.abs(np.diff(res.run("invariant").u - res.run("computed_torque").u, axis=0))
        return float(np.max(du)), float(np.max(du[0]))
    smooth, smooth0 = harmonic_steps(r)
    paper, paper0 = harmonic_steps(design_result)
    assert smooth < paper and smooth0 < 0.1 * paper0, (smooth, paper, smooth0, paper0)


def test_cli_design_writes_all_outputs(tmp_path):
    """A user's run in its own process, on the small robust fixture's config (1 kHz, 4 periods)."""
    from .fixture_designs import FIXTURES
    out = tmp_path / "d"
    proc = subprocess.run([sys.executable, "-m", "codegen.cli", "design", "--config",
                           str(FIXTURES / "design_small" / "config.toml"), "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "natural motion" in proc.stderr            # progress shown
    data = json.loads((out / "design.json").read_text())
    for key in ("natural_frequency_hz", "move", "harmonics", "invariance_error", "residual", "attenuation_db",
                "torque_change_ratio", "robustness", "optimizer"):
        assert key in data
    report = (out / "report.md").read_text()
    for fig in ("natural_motion.png", "parameter.png", "torques.png", "residual.png", "robustness.png"):
        assert f"]({fig})" in report
        assert (out / fig).stat().st_size > 10_000
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_cli_help():
    proc = subprocess.run([sys.executable, "-m", "codegen.cli", "design", "--help"], capture_output=True, text=True)
    assert proc.returncode == 0 and "--preset" in proc.stdout


def _quick(cfg, **sections):
    from dataclasses import replace
    cfg = replace(cfg, evaluation=replace(cfg.evaluation, stiffness_scales=(), shapers=()))
    for name, kw in sections.items():
        cfg = replace(cfg, **{name: replace(getattr(cfg, name), **kw)})
    return cfg


def test_static_sag_precompensation_puts_true_endpoint_on_arc(preset):
    from codegen.design.problem import prepare
    pr, _ = prepare(_quick(preset, path={"compensate_static_sag": True}))
    for q, s in ((pr.nominal.q_start, 0.0), (pr.nominal.q_end, pr.arc.length)):
        tip = pr.model.points(q, pr.params)["tip"]
        assert np.linalg.norm(tip - pr.arc.nominal_point(s)) < 1e-9
    plain, _ = prepare(_quick(preset))
    tip = plain.model.points(plain.nominal.q_start, plain.params)["tip"]
    assert np.linalg.norm(tip - plain.arc.nominal_point(0.0)) > 1e-4   # the sag it removes is real


def test_paper_l1_objective(preset):
    from codegen.design.pipeline import design
    r = design(_quick(preset, optimizer={"objective": "l1"}))
    s = r.summary
    assert s["optimizer"]["objective"] == "l1"
    assert s["optimizer"]["final_residual"] < 1e-3 * s["optimizer"]["initial_residual"]
    assert s["attenuation_db"] >= 40
