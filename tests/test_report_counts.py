"""What a robust design's residual means against its sensing: design.json ``encoder_count_at_tip_m``
(one count of the base joint's encoder at the controlled point) and the report's lines built on it
(codegen.report.design_report._counts_line, _d_over_p)."""
from __future__ import annotations

import json
import math
import re

import pytest

from codegen.report.design_report import _counts_line, _d_over_p

from .fixture_designs import DESIGNS, FIXTURES


@pytest.mark.parametrize("name", DESIGNS)
def test_count_at_tip_is_radius_times_lsb(name):
    s = json.loads((FIXTURES / name / "design.json").read_text())
    if s["control"]["structure"] != "robust":
        assert "encoder_count_at_tip_m" not in s         # no encoders: nothing to compare with
        assert _counts_line(s) == ""
        return
    want = s["move"]["radius_m"] * 2 * math.pi / s["control"]["encoder_counts_per_rev"]
    assert s["encoder_count_at_tip_m"] == pytest.approx(want, rel=1e-12)


@pytest.mark.parametrize("radius,cpr,ct,inv", [
    (0.924, 52_428_800, 2.26e-7, 4.85e-8),
    (0.6, 4096, 1e-3, 2e-5),
    (1.3, 2**24, 3e-9, 3e-9),
])
def test_counts_line_states_both_residuals_in_counts(radius, cpr, ct, inv):
    lsb_m = radius * 2 * math.pi / cpr
    s = {"encoder_count_at_tip_m": lsb_m,
         "residual": {"computed_torque": {"peak_beam_deflection_m": ct}, "invariant": {"peak_beam_deflection_m": inv}}}
    line = _counts_line(s)
    assert f"{lsb_m:.3g} m" in line
    m = re.search(r"is ([\d.]+) of those counts, the invariant harmonics' ([\d.]+):", line)
    assert m, line
    assert float(m[1]) == pytest.approx(ct / lsb_m, abs=0.006)
    assert float(m[2]) == pytest.approx(inv / lsb_m, abs=0.006)


@pytest.mark.parametrize("kp,kd,rate", [(1.0, 0.1, 2000.0), (250.0, 12.0, 1000.0), (3.0, 3.0, 500.0)])
def test_d_over_p_is_kd_over_kp_t(kp, kd, rate):
    s = {"control": {"servo": {"kp": [kp, 2 * kp], "kd": [kd, kd]}, "rate_hz": rate}}
    assert _d_over_p(s) == pytest.approx(kd * rate / kp)
