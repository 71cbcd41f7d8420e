"""Zero dynamics: lambda = 1 is refused, lambda = 0 is stable; PSD and eigen-analysis agree."""
import re
from dataclasses import replace

import pytest

from codegen.design.problem import arc_path, prepare, zero_dynamics_along
from codegen.model.arm import ArmModel
from codegen.model.zero_dynamics import UnstableZeroDynamics


def test_true_endpoint_output_is_refused(preset):
    cfg = replace(preset, model=replace(preset.model, output_lambda=1.0))
    with pytest.raises(UnstableZeroDynamics, match=r"lambda = 1 .*largest eigenvalue real part \+\d"):
        prepare(cfg)


@pytest.mark.parametrize("payload_kg", [1.0, 3.0])
def test_refusal_names_the_largest_stable_lambda(preset, payload_kg):
    """The refusal's lambda is one the same check accepts, and a slightly larger one it refuses."""
    cfg = replace(preset, model=replace(preset.model, output_lambda=1.0, payload_mass_kg=payload_kg))
    with pytest.raises(UnstableZeroDynamics) as e:
        prepare(cfg)
    lim = float(re.search(r"largest stable lambda on this arm and path is ([0-9.]+)", str(e.value)).group(1))
    assert 0.0 < lim < 1.0
    arm = cfg.arm_params()
    model = ArmModel.get(*arm.n_modes)

    def worst(lam: float) -> float:
        return max(z.max_real for _, z, _ in zero_dynamics_along(model, arm.with_lambda(lam).vector(),
                                                                 arc_path(cfg), cfg.path.elbow_sign))
    assert worst(lim) <= 0.0 < worst(min(1.0, lim + 0.003))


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
