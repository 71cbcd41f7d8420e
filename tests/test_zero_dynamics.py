"""Zero dynamics: lambda = 1 is refused, lambda = 0 is stable; PSD and eigen-analysis agree."""
from dataclasses import replace

import pytest

from codegen.design.problem import prepare
from codegen.model.zero_dynamics import UnstableZeroDynamics


def test_true_endpoint_output_is_refused(preset):
    cfg = replace(preset, model=replace(preset.model, output_lambda=1.0))
    with pytest.raises(UnstableZeroDynamics, match=r"lambda = 1 .*largest eigenvalue real part \+\d"):
        prepare(cfg)


def test_natural_frequency_psd_matches_eigen(problem):
    _, diag = problem
    assert 4.25 <= diag["f_psd"] <= 4.33
    assert 4.25 <= diag["f_eigen"] <= 4.33
    assert abs(diag["f_psd"] - diag["f_eigen"]) / diag["f_eigen"] < 0.01
    assert all(v < 0 for _, v in diag["zero_dynamics_path"])


def test_preset_calibration(preset):
    from codegen.design.calibrate import calibrate_stiffness, first_mode_hz
    assert abs(first_mode_hz(preset) - 4.2915) / 4.2915 < 1e-3
    cal = calibrate_stiffness(preset, 4.2915)
    assert abs(cal.model.link1.EI_Nm2 - preset.model.link1.EI_Nm2) / preset.model.link1.EI_Nm2 < 1e-4
