"""The robust structure's residual samples whole control ticks, the same instants on every grid.

At 1.5 kHz, 5 ms is 7.5 ticks: sampled in integration steps, the design's grid and the coarser grid of
the sensitivities (Problem.coarse) gave residual vectors of different lengths, and `invctl design`
died in the optimizer's matrix product (payload 2 kg, arc 0.8 rad, 12 periods, 1.5 kHz).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from codegen.design.config import load_config
from codegen.design.problem import invariant_reference, prepare

from .fixture_designs import FIXTURES


@pytest.mark.parametrize("rate", [1000.0, 1250.0, 1500.0, 2000.0, 2400.0])
def test_design_and_coarse_grids_sample_the_same_instants(rate):
    cfg = load_config(FIXTURES / "design_small" / "config.toml")
    cfg = replace(cfg, move=replace(cfg.move, control_rate_hz=rate))
    pr = prepare(cfg)[0]
    coarse = pr.coarse(cfg.optimizer.sensitivity_dt_s)
    ref = invariant_reference(pr)
    fine, crude = pr.residuals([(ref, pr.nominal)]), coarse.residuals([(ref, pr.nominal)])
    assert fine.shape == crude.shape
    # the same instants, so the two agree to the coarser integration's error
    assert np.max(np.abs(fine - crude)) < 0.05 * np.max(np.abs(fine))


def test_design_at_1500_hz_completes(tmp_path):
    from codegen.cli import main
    cfg = tmp_path / "c.toml"
    cfg.write_text((FIXTURES / "design_small" / "config.toml").read_text().replace("control_rate_hz = 1000.0",
                                                                                  "control_rate_hz = 1500.0"))
    out = tmp_path / "d"
    assert main(["design", "--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    assert (out / "design.json").is_file()
