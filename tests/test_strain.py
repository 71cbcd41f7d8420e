"""Root strain gauges in the design loop ([sensors] strain): the gauge model, the kernel's
strain-rate term against the sampled loop's linear model, the automatic gain, and the refusals."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from codegen.model.beam_modes import shape
from codegen.design.config import ConfigError, config_from_dict, load_preset
from codegen.design.problem import DesignError, _stability_plants, prepare
from codegen.control.joint_servo import STRAIN_GAINS, clamped_modal_decay, sampled_spectral_radius, strain_rows
from codegen.control.sim import SimulationError
from codegen.motion.trajectory import Reference


@pytest.mark.parametrize("section,key,value", [
    ("sensors", "strain", 1),
    ("sensors", "strain_gauge_offset_m", 0.0),
    ("sensors", "strain_gauge_offset_m", 0.8),
    ("sensors", "strain_lsb", 0.0),
    ("sensors", "strain_noise", -1e-8),
    ("sensors", "strain_noise", 2e-3),
    ("plant", "strain_noise", 2e-3),
    ("plant", "seed", -1),
    ("plant", "seed", 2**31),
    ("control", "strain_rate_gain", 2e6),
])
def test_strain_config_values_are_checked(section, key, value):
    with pytest.raises(ConfigError, match=rf"{section}\.{key}"):
        config_from_dict({section: {key: value}})


def test_plant_strain_noise_negative_means_the_sensors_value():
    cfg = config_from_dict({"plant": {"strain_noise": -1.0, "seed": 7}, "sensors": {"strain": True}})
    assert cfg.plant.strain_noise < 0 and cfg.plant.seed == 7


@pytest.mark.parametrize("seed", range(4))
def test_strain_rows_are_the_root_curvature_times_the_gauge_offset(seed):
    """Generated mode counts, lengths and offsets: each row entry against the deflection's second
    derivative at the root by finite differences of the mode shape itself (w(0) = w'(0) = 0)."""
    rng = np.random.default_rng(seed)
    n1, n2 = (int(v) for v in rng.integers(1, 5, 2))
    l1, l2 = rng.uniform(0.2, 1.5, 2)
    off = float(rng.uniform(1e-3, 2e-2))
    rows = strain_rows(n1, n2, l1, l2, off)
    assert rows.shape == (2, 2 + n1 + n2)
    assert np.all(rows[:, :2] == 0) and np.all(rows[0, 2 + n1:] == 0) and np.all(rows[1, 2:2 + n1] == 0)
    for j, (n, L, first) in enumerate(((n1, l1, 2), (n2, l2, 2 + n1))):
        for i in range(n):
            h = 1e-3 * L
            w = lambda s: L * float(shape(i, s / L))  # noqa: E731
            curv = 2 * (2 * w(h / 2) / (h / 2) ** 2) - 2 * w(h) / h ** 2    # Richardson: 2 w(h)/h^2 = w'' + O(h)
            assert rows[j, first + i] == pytest.approx(off * curv, rel=1e-5)


@pytest.fixture(scope="module")
def strained():
    """The preset (robust) with root strain gauges and the automatic strain-rate gain, on the 20-bit encoder
    the gauge figures were measured with: an unstable gain grows from the encoders' quantization, which
    the preset's 16x finer encoder seeds 16x smaller (it then takes longer than the short run to blow up)."""
    cfg = load_preset("neusser2022")
    cfg = dataclasses.replace(cfg, sensors=dataclasses.replace(cfg.sensors, strain=True, encoder_counts_per_rev=52428800))
    return cfg, prepare(cfg)[0]


def _limits(cfg, pr):
    T = 1.0 / cfg.move.control_rate_hz
    plants = _stability_plants(cfg, pr.model, pr.path, pr.nominal.q_end)
    return plants, [math.exp(-0.5 * clamped_modal_decay(pr.model, pp, qq) * T) for pp, qq in plants]


def test_automatic_gain_is_the_largest_candidate_the_corner_plants_allow(strained):
    cfg, pr = strained
    sv = pr.servo
    g = sv.strain_gain[0]
    assert sv.strain_gain[0] == sv.strain_gain[1] and g in STRAIN_GAINS
    plants, lims = _limits(cfg, pr)
    d = cfg.control.delay_margin_ticks

    def worst(gain):
        return max(sampled_spectral_radius(pr.model, pp, qq, sv.kp, sv.kd, sv.ki, cfg.move.control_rate_hz, dd,
                                           (gain, gain), sv.strain_rows) - lim
                   for (pp, qq), lim in zip(plants, lims) for dd in (0, d))
    assert worst(g) <= 0
    larger = [c for c in STRAIN_GAINS if c > g]
    assert larger and all(worst(c) > 0 for c in larger)


def _short_run(pr, plant, seconds=0.4):
    n = int(round(seconds / pr.dt / pr.ctrl_substeps)) * pr.ctrl_substeps
    return pr.simulate([pr.run(Reference(pr.quintic()), plant)], n, decimate=pr.ctrl_substeps)


def test_kernel_strain_feedback_diverges_exactly_where_the_linear_model_says(strained):
    """Gains the sampled loop's linear model calls unstable with 2 ticks of delay (radius > 1) make
    the kernel diverge within 0.4 s of the move; the automatic gain and the unstable gain without
    delay (radius < 1) stay bounded."""
    cfg, pr = strained
    sv = pr.servo
    rate = cfg.move.control_rate_hz
    for g, d in ((sv.strain_gain[0], 2), (600.0, 2), (600.0, 0)):
        rad = sampled_spectral_radius(pr.model, pr.params, pr.nominal.q_end, sv.kp, sv.kd, sv.ki, rate, d,
                                      (g, g), sv.strain_rows)
        prg = dataclasses.replace(pr, servo=dataclasses.replace(sv, strain_gain=(g, g)))
        plant = prg.plant(delay_ticks=d)
        if rad > 1.01:
            with pytest.raises(SimulationError):
                _short_run(prg, plant)
        else:
            assert rad < 1.0
            res = _short_run(prg, plant)
            assert np.all(np.isfinite(res.x)) and np.max(np.abs(res.u)) < 100.0


def test_strain_noise_is_seeded_and_reaches_the_torque_only_through_the_gain(strained):
    cfg, pr = strained
    a, b = (_short_run(pr, pr.plant(strain_noise=5e-8, seed=s)) for s in (3, 3))
    c = _short_run(pr, pr.plant(strain_noise=5e-8, seed=4))
    assert np.array_equal(a.u, b.u)
    assert not np.array_equal(a.u, c.u)
    off = dataclasses.replace(pr, servo=dataclasses.replace(pr.servo, strain_gain=(0.0, 0.0)))
    quiet, noisy = (_short_run(off, off.plant(strain_noise=nz, seed=3)) for nz in (0.0, 5e-8))
    assert np.array_equal(quiet.u, noisy.u)


def test_an_explicit_gain_that_destabilizes_the_loop_is_refused():
    cfg = load_preset("neusser2022")
    cfg = dataclasses.replace(cfg, sensors=dataclasses.replace(cfg.sensors, strain=True),
                              control=dataclasses.replace(cfg.control, strain_rate_gain=600.0))
    with pytest.raises(DesignError, match="control.strain_rate_gain = 600"):
        prepare(cfg)


def test_strain_gauges_with_the_exact_structure_are_refused():
    cfg = load_preset("neusser2022")
    cfg = dataclasses.replace(cfg, sensors=dataclasses.replace(cfg.sensors, strain=True),
                              control=dataclasses.replace(cfg.control, structure="exact"))
    with pytest.raises(DesignError, match="sensors.strain"):
        prepare(cfg)
