"""``[harmonics] base``: the invariant harmonics on a ZV/ZVD/EI-shaped quintic (w_A) that still ends at T.

What must hold: the harmonics stay invariant on any base (the endpoint arrives exactly, in floats and
in the generated integers), computed torque stays the plain quintic over the move (so the dB figures
keep their meaning), the integer reference of the plain quintic is today's to the bit, the generated
C of a shaped design is bit-exact with its Python model and tracks the design, and bad bases are
refused naming the field.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from codegen.cli import main
from codegen.ctrlgen.reference import build_tables, eval_ref
from codegen.design.artifact import ArtifactError, DesignArtifact
from codegen.design.config import ConfigError, config_from_dict, load_config
from codegen.motion.trajectory import BASE_SHAPES, Harmonic, Quintic, Reference, Septic, base_shaper, rest_to_rest

from .fixture_designs import FIXTURES


def _reference(base: str, basis: str, rng: np.random.Generator, f_n: float, periods: int, span: float,
               degree: int = 5) -> Reference:
    T = periods / f_n
    sh = base_shaper(base, f_n, float(rng.uniform(0.0, 0.3)))
    hs = tuple(Harmonic(k, f_n, tuple(rng.normal(0.0, 0.05, int(round(k * periods)))), -math.pi / 2, basis)
               for k in (1.0, 0.5, 2.5))
    return Reference(rest_to_rest(degree, span, T - (sh.duration if sh else 0.0)), hs, sh)


CASES = [(base, basis, seed, degree) for base in BASE_SHAPES for basis in ("paper", "smooth") for seed in range(2)
         for degree in (5, 7)]


@pytest.mark.parametrize("base,basis,seed,degree", CASES)
def test_harmonics_on_any_base_arrive_exactly(base, basis, seed, degree):
    rng = np.random.default_rng(seed)
    # periods even: k = 0.5 and 2.5 must fit whole periods
    f_n, periods, span = float(rng.uniform(0.8, 3.0)), 2 * int(rng.integers(3, 9)), float(rng.uniform(0.4, 2.3))
    ref = _reference(base, basis, rng, f_n, periods, span, degree)
    assert ref.quintic.degree == degree
    assert ref.duration == pytest.approx(periods / f_n, rel=1e-12)
    p, pd, pdd = ref.eval(np.array([ref.duration, ref.duration + 0.5]))
    assert np.allclose(p, span, rtol=0, atol=1e-12 * span) and np.allclose(pd, 0, atol=1e-12)
    assert np.allclose(pdd, 0, atol=1e-9)
    # the integer reference ends exactly at the span (what HOLD commands), and follows the float one
    rate = float(rng.choice([500.0, 1000.0, 2000.0]))
    tab = build_tables(ref, rate)
    assert tab.degree == degree
    assert tab.move_ticks == math.ceil(ref.duration * rate - 1e-9)
    assert len(tab.base) == (1 if base == "quintic" else len(ref.shaper.amplitudes))
    assert sum(b.span for b in tab.base) == tab.span
    pe, pde, pdde, fl = eval_ref(tab, np.array([tab.move_ticks, tab.move_ticks + 7]))
    assert pe.tolist() == [tab.span] * 2 and pde.tolist() == [0, 0] and pdde.tolist() == [0, 0] and not fl.any()
    k = np.arange(tab.move_ticks)
    pi, pdi, _, fl = eval_ref(tab, k)
    pf, pdf, _ = ref.eval((k + 0.5) / rate)
    assert not fl.any()
    assert np.max(np.abs(pi * 2.0 ** -tab.q_p - pf)) < 1e-6 * max(1.0, span)
    assert np.max(np.abs(pdi * 2.0 ** -tab.q_pd - pdf)) < 1e-5 * max(1.0, np.max(np.abs(pdf)))


@pytest.mark.parametrize("seed", range(4))
def test_septic_is_rest_to_rest_with_continuous_jerk(seed):
    """The septic's closed forms: p from 0 to span, pdot and pddot their derivatives, and velocity,
    acceleration and jerk zero at both ends (the quintic's jerk steps to 60 span/T^3 there)."""
    rng = np.random.default_rng(seed)
    span, T = float(rng.uniform(0.3, 2.5)), float(rng.uniform(2.0, 20.0))
    sp, qu = Septic(span, T), Quintic(span, T)
    assert sp.degree == 7 and qu.degree == 5 and sp != qu
    t = np.linspace(0.0, T, 20001)
    p, pd, pdd = sp.eval(t)
    assert p[0] == 0.0 and p[-1] == pytest.approx(span, rel=1e-14) and pd[0] == pd[-1] == 0.0 and pdd[-1] == 0.0
    assert np.all(np.diff(p) >= -1e-13 * span)          # monotone, to the rounding of the expanded form
    dt = t[1] - t[0]
    assert np.max(np.abs(np.gradient(p, dt) - pd)) < 1e-6 * np.max(pd)
    assert np.max(np.abs(np.gradient(pd, dt) - pdd)) < 1e-5 * np.max(np.abs(pdd))
    h = 1e-4 * T
    jerk = lambda x, e: (e.eval(np.array([x + h]))[2][0] - e.eval(np.array([x]))[2][0]) / h  # noqa: E731
    for x in (0.0, T - h):
        assert abs(jerk(x, sp)) < 1e-3 * 60 * span / T**3 < abs(jerk(x, qu))
    assert rest_to_rest(7, span, T) == sp and rest_to_rest(5, span, T) == qu
    with pytest.raises(ValueError, match="base degree"):
        rest_to_rest(6, span, T)


def test_septic_tables_constants():
    """One impulse: 140 span / T and 420 span / T^2, and the C macro that selects the septic."""
    tab = build_tables(Reference(Septic(1.2, 7.0)), 1000.0)
    (b,) = tab.base
    assert tab.degree == 7 and b.span == tab.span
    assert b.c_pd == math.floor(140 * 1.2 / 7.0 * 2.0 ** tab.q_cpd + 0.5)
    assert b.c_pdd == math.floor(420 * 1.2 / 49.0 * 2.0 ** tab.q_cpdd + 0.5)


def test_plain_quintic_tables_unchanged():
    """One impulse at 0 of the whole span: the constants of the single-quintic generator before the base."""
    ref = Reference(Quintic(1.2, 7.0))
    tab = build_tables(ref, 1000.0)
    (b,) = tab.base
    assert b.s_off == 0 and b.span == tab.span
    assert b.c_pd == math.floor(30 * 1.2 / 7.0 * 2.0 ** tab.q_cpd + 0.5)
    assert b.c_pdd == math.floor(60 * 1.2 / 49.0 * 2.0 ** tab.q_cpdd + 0.5)


def test_bad_base_is_refused_naming_the_field():
    with pytest.raises(ConfigError, match=r"harmonics\.base.*quintic, zv, zvd, ei"):
        config_from_dict({"harmonics": {"base": "zvdd"}})
    for bad in (6, 3, 9, -1):
        with pytest.raises(ConfigError, match=r"harmonics\.base_degree.*5, 7.*or 0"):
            config_from_dict({"harmonics": {"base_degree": bad}})
    for bad in (0.0, -0.1, 1.5):
        with pytest.raises(ConfigError, match=r"harmonics\.max_torque_change"):
            config_from_dict({"harmonics": {"max_torque_change": bad}})


def test_base_longer_than_half_the_move_is_refused(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text((FIXTURES / "design_small" / "config.toml").read_text().replace("periods = 4", "periods = 1")
                   + '\n[harmonics]\nk = [1.0]\nbase = "zvd"\n')
    out = tmp_path / "out"
    assert main(["design", "--config", str(cfg), "--out", str(out), "--quiet"]) == 2
    assert not out.exists()


def test_artifact_base_round_trip_and_refusals():
    d = json.loads((FIXTURES / "design_small" / "design.json").read_text())
    art = DesignArtifact.from_json(d)
    assert art.move.base is None and art.move.quintic_s == art.move.duration_s
    d["move"]["base"] = {"name": "zvd", "amplitudes": [0.25, 0.5, 0.25], "times_s": [0.0, 0.5, 1.0]}
    art = DesignArtifact.from_json(d)
    assert art.move.base.name == "zvd" and art.move.quintic_s == pytest.approx(art.move.duration_s - 1.0)
    assert DesignArtifact.from_json(art.to_json()).move.base == art.move.base
    for bad, msg in ((dict(name="zz"), "move.base.name"), (dict(amplitudes=[0.3, 0.5, 0.25]), "summing to 1"),
                     (dict(times_s=[0.0, 1.0, 0.5]), "move.base.times_s"), (dict(times_s=[0.0, 0.5]), "move.base.times_s")):
        e = json.loads(json.dumps(d))
        e["move"]["base"].update(bad)
        with pytest.raises(ArtifactError, match=msg):
            DesignArtifact.from_json(e)
    d["move"]["base"]["degree"] = 7
    art = DesignArtifact.from_json(d)
    assert art.move.base_degree == 7 and isinstance(art.move.polynomial, Septic)
    assert DesignArtifact.from_json(art.to_json()).move.base_degree == 7
    for bad in (6, "7", True):
        e = json.loads(json.dumps(d))
        e["move"]["base"]["degree"] = bad
        with pytest.raises(ArtifactError, match="move.base.degree"):
            DesignArtifact.from_json(e)
    del d["move"]["base"]["degree"]   # written before the septic: the quintic
    assert DesignArtifact.from_json(d).move.base_degree == 5
    del d["move"]["base"]      # written before the base: the quintic
    assert DesignArtifact.from_json(d).move.base is None


@pytest.fixture(scope="module")
def shaped(tmp_path_factory):
    """design_small's config on a ZVD base and on the quintic: designed, generated, verified."""
    base = tmp_path_factory.mktemp("shaped")
    out = {}
    for name in ("quintic", "zvd", "septic"):
        cfg = small_config("zvd" if name == "septic" else name, base, degree=7 if name == "septic" else 5)
        d = base / name
        assert main(["design", "--config", str(cfg), "--out", str(d), "--quiet"]) == 0
        out[name] = d
    for name in ("zvd", "septic"):
        assert main(["generate", str(out[name]), "--quiet"]) == 0
        main(["verify", str(out[name]), "--no-mismatch", "--quiet"])
    return out


def test_shaped_design_keeps_computed_torque_and_records_its_base(shaped):
    q = json.loads((shaped["quintic"] / "design.json").read_text())
    z = json.loads((shaped["zvd"] / "design.json").read_text())
    assert z["config"]["harmonics"]["base"] == "zvd" and z["move"]["base"]["name"] == "zvd"
    assert sum(z["move"]["base"]["amplitudes"]) == pytest.approx(1.0, abs=1e-12)
    assert z["move"]["duration_s"] == q["move"]["duration_s"]
    # computed torque is the plain quintic over the same move in both designs: the same run
    assert z["residual"]["computed_torque"] == q["residual"]["computed_torque"]
    assert z["invariance_error"] == {"p_end": 0.0, "pdot_end": 0.0}
    assert z["residual"]["invariant"] != q["residual"]["invariant"]
    assert "shaped by ZVD at f_N" in (shaped["zvd"] / "report.md").read_text()
    assert "the paper's rest-to-rest quintic over the whole move" in (shaped["quintic"] / "report.md").read_text()
    # the septic base: the same move and computed torque (the paper's quintic), its own w_A recorded
    sp = json.loads((shaped["septic"] / "design.json").read_text())
    assert sp["move"]["base"]["degree"] == 7 and "degree" not in z["move"]["base"]
    assert sp["move"]["duration_s"] == z["move"]["duration_s"]
    assert sp["residual"]["computed_torque"] == q["residual"]["computed_torque"]
    assert sp["invariance_error"] == {"p_end": 0.0, "pdot_end": 0.0}
    assert "septic (jerk continuous" in (shaped["septic"] / "report.md").read_text()


@pytest.mark.parametrize("name", ["zvd", "septic"])
def test_shaped_design_generates_bit_exact_c_that_tracks_it(shaped, name):
    d = shaped[name]
    tables = (d / "c" / "ivc_tables.c").read_text()
    assert tables.count("UINT64_C(") >= 3 and "ivc_ref_base[IVC_REF_N_BASE]" in tables
    internal = (d / "c" / "ivc_internal.h").read_text()
    assert "#define IVC_REF_N_BASE 3" in internal
    assert f"#define IVC_REF_DEGREE {7 if name == 'septic' else 5}" in internal
    res = json.loads((d / "verify.json").read_text())
    assert res["checks"]["bit_exact"], res["checks"]
    assert res["checks"]["closed_loop_deflection_within_3db_of_design"], res["checks"]
    assert res["checks"]["torque_error_below_1e-4_of_range"], res["checks"]


def test_robust_design_on_a_shaped_base_screens_against_computed_torque(tmp_path):
    """On a shaped base the family with every amplitude zero is the base, not computed torque: the
    robust design's screening (its exchange rule and messages: "dB below computed torque") is against
    the plain quintic on each screening plant, and a grid without the nominal point still polishes."""
    from dataclasses import replace

    from codegen.design.problem import prepare
    from codegen.design.robust import _model_plant, local_residuals, robust_design, sensitivity_grid
    cfg = load_config(small_config("zvd", tmp_path))
    rc = replace(cfg.robust, enabled=True, stiffness_scales=(0.9, 1.0, 1.1), payload_scales=(1.0,), exchange_rounds=0,
                 screen_stiffness_step=0.2, screen_payload_step=0.2)
    problem = prepare(replace(cfg, robust=rc))[0]
    rob = robust_design(problem, rc)
    coarse = sensitivity_grid(problem, rc)
    sub = coarse.ctrl_substeps if coarse is not problem else 0
    for row in rob.screening:
        pl = [_model_plant(problem, (row["stiffness_scale"], row["payload_scale"]))]
        ct = np.linalg.norm(local_residuals(problem, Reference(problem.quintic()), problem.dt, problem.n_move, pl,
                                            [np.zeros(0)], sub)[0, 0])
        r = np.linalg.norm(local_residuals(problem, rob.reference.with_amplitudes(np.zeros(len(
            rob.reference.amplitude_vector()))), problem.dt, problem.n_move, pl, [rob.reference.amplitude_vector()],
            sub)[0, 0])
        assert row["relative_residual_db"] == pytest.approx(20 * math.log10(ct / r), abs=1e-6)
    assert any(h.get("round") == "nominal polish" for h in rob.history)


def small_config(base: str, directory: Path, degree: int = 5) -> Path:
    """design_small's config on ``base`` (and ``degree``), written to DIRECTORY/BASE[-DEGREE].toml."""
    cfg = directory / (f"{base}.toml" if degree == 5 else f"{base}-{degree}.toml")
    cfg.write_text((FIXTURES / "design_small" / "config.toml").read_text()
                   + f'\n[harmonics]\nbase = "{base}"\nbase_degree = {degree}\n')
    return cfg


@pytest.mark.parametrize("base,degree,seed", [(b, d, s) for b in BASE_SHAPES for d in (5, 7) for s in range(3)])
def test_integer_base_within_six_lsb_of_the_float_base(base, degree, seed):
    """w_A in integers on any base, degree, move and rate: within 6 LSB of p from the float one over the
    whole move (3.6-4.3 LSB at worst). Each polynomial runs on the nearer half of s as Horner steps that round
    once each; powers of a small s rounded in Q30 times the septic's 35 were up to 31 LSB off near the ends."""
    rng = np.random.default_rng(100 + seed)
    f_n, periods, span = float(rng.uniform(0.8, 3.0)), int(rng.integers(4, 30)), float(rng.uniform(0.4, 2.3))
    T = periods / f_n
    sh = base_shaper(base, f_n, float(rng.uniform(0.0, 0.3)))
    ref = Reference(rest_to_rest(degree, span, T - (sh.duration if sh else 0.0)), (), sh)
    rate = float(rng.choice([r for r in (500.0, 1000.0, 2000.0, 4000.0) if T * r < 30000]))
    tab = build_tables(ref, rate)
    k = np.arange(tab.move_ticks + 1)
    p_int, _, _, fl = eval_ref(tab, k)
    p_float = ref.eval(np.minimum((k + 0.5) / rate, ref.duration))[0]
    assert not fl.any()
    assert np.max(np.abs(p_int - p_float * 2.0 ** tab.q_p)) <= 6.0
    assert p_int[-1] == tab.span


def _light_long_arm():
    """Not the preset: 0.3 kg over a 2 rad arc, 14 periods (2 kHz), where the septic's larger peak
    acceleration (7.5 span/T^2 against 5.8) moves the torque farthest from computed torque's."""
    from dataclasses import replace
    from codegen.design.config import load_preset
    cfg = load_preset("neusser2022")
    return replace(cfg, model=replace(cfg.model, payload_mass_kg=0.3), path=replace(cfg.path, span_rad=2.0),
                   move=replace(cfg.move, periods=14))


@pytest.mark.parametrize("name", ["preset", "light_long_arm"])
def test_automatic_base_degree_takes_the_septic_within_the_torque_bound(name):
    """[harmonics] base_degree = 0 (the preset's): the septic when its base alone changes the torque by at
    most harmonics.max_torque_change, else the quintic; a bound just below or just above the septic's
    measured change flips the choice, and the problem's config names the degree taken, so that w_A is
    that polynomial. On the preset the septic's change is the design's torque change (measured 4.662 %
    both: the harmonics add 3e-8 of it)."""
    from dataclasses import replace
    from codegen.design.config import load_preset
    from codegen.design.problem import base_torque_change, choose_base_degree, prepare
    cfg = load_preset("neusser2022") if name == "preset" else _light_long_arm()
    assert cfg.harmonics.base_degree == 0 and cfg.harmonics.max_torque_change == 0.05
    problem, diag = prepare(cfg)
    bc = diag["base_check"]
    # the servoed arm's first mode is what the natural motion's PSD finds (measured 3.4 % and 4.7 % apart;
    # the light arm's is damped to 0.34 by the servo, and a cut at 0.3 took a 37 Hz link mode for it)
    assert abs(diag["f_psd"] - diag["f_eigen"]) / diag["f_eigen"] < 0.06, (diag["f_psd"], diag["f_eigen"])
    septic = replace(problem, config=replace(problem.config, harmonics=replace(problem.config.harmonics, base_degree=7)))
    change = base_torque_change(septic)
    assert 0 < change < 0.5
    assert bc["degree"] == (7 if change <= 0.05 else 5) == problem.config.harmonics.base_degree
    assert problem.base().quintic.degree == bc["degree"]
    assert bc["degree"] == (7 if name == "preset" else 5)      # measured 4.66 % and 10.5 %
    for bound, degree in ((0.99 * change, 5), (1.01 * change, 7)):
        cfg_b = replace(problem.config, harmonics=replace(problem.config.harmonics, base_degree=0, max_torque_change=bound))
        chosen, rec = choose_base_degree(replace(problem, config=cfg_b))
        assert chosen.config.harmonics.base_degree == degree and rec["degree"] == degree, (bound, rec)
        assert [d["degree"] for d in rec["dropped"]] == ([7] if degree == 5 else [])
        assert rec.get("torque_change_ratio", rec["dropped"][0]["torque_change_ratio"] if rec["dropped"] else None) \
            == pytest.approx(change, rel=1e-12)
    # an explicit degree is kept and not measured
    explicit = replace(problem, config=replace(problem.config, harmonics=replace(problem.config.harmonics, base_degree=5)))
    assert choose_base_degree(explicit) == (explicit, None)


def test_automatic_base_degree_says_when_even_the_quintic_is_past_the_bound():
    """The light long arm takes the quintic (the septic base alone: 10.5 %), whose ZVD-shaped torques are
    themselves 5.54 % off computed torque's: design.json base_check says within_bound false, the design
    warns, and the report says it; on the preset within_bound is true (test_joint_servo)."""
    from dataclasses import replace
    from codegen.design.pipeline import design
    cfg = _light_long_arm()
    cfg = replace(cfg, evaluation=replace(cfg.evaluation, stiffness_scales=(), shapers=(), damping_scales=(), delay_ticks=()))
    said = []
    res = design(cfg, said.append)
    bc = res.summary["base_check"]
    assert bc["degree"] == 5 and [d["degree"] for d in bc["dropped"]] == [7]
    assert res.summary["torque_change_ratio"] > 0.05 and bc["within_bound"] is False
    assert any(m.startswith("warning: harmonics.base_degree = 0 took the degree-5 base") for m in said), said
    from codegen.report.design_report import base_choice
    assert "still past that bound" in base_choice(bc)
