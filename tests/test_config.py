"""Configuration validation: clear errors naming the field; bad input writes nothing."""
import textwrap

import pytest

from codegen.cli import main
from codegen.design.config import ConfigError, config_from_dict


@pytest.mark.parametrize("data, match", [
    ({"model": {"link1": {"mass_kg": -1.0}}}, r"model\.link1\.mass_kg: must be > 0"),
    ({"model": {"link2": {"length_m": 0}}}, r"model\.link2\.length_m: must be > 0"),
    ({"model": {"link1": {"EI_Nm2": 0.0}}}, r"model\.link1\.EI_Nm2: must be > 0"),
    ({"model": {"payload_mass_kg": 0.0}}, r"payload_mass_kg: must be > 0"),
    ({"model": {"output_lambda": 1.5}}, r"output_lambda: must be in \[0, 1\]"),
    ({"model": {"colour": "red"}}, r"model: unknown key\(s\) colour"),
    ({"harmonics": {"phase_rad": 0.3}}, r"harmonics\.phase_rad: must be \+-pi/2"),
    ({"harmonics": {"basis": "wavelet"}}, r"harmonics\.basis: must be one of"),
    ({"path": {"elbow_angle_rad": 0.0}}, r"kinematic singularities"),
    ({"move": {"periods": 2.5}}, r"move\.periods: must be an integer"),
    ({"optimizer": {"objective": "max"}}, r"optimizer\.objective"),
    ({"optimizer": {"memory_tol": 1.0}}, r"optimizer\.memory_tol: must be in \[0, 1\)"),
    ({"optimizer": {"memory_tol": -1e-5}}, r"optimizer\.memory_tol: must be in \[0, 1\)"),
])
def test_bad_values_name_the_field(data, match):
    with pytest.raises(ConfigError, match=match):
        config_from_dict(data)


def _write(tmp_path, text):
    p = tmp_path / "c.toml"
    p.write_text(textwrap.dedent(text))
    return p


@pytest.mark.parametrize("toml, match", [
    ("[model.link1]\nmass_kg = -0.5\n", "mass_kg: must be > 0"),
    ("[harmonics]\nk = [1.0, 0.3]\n", "periods must fit the move"),
    ("[path]\nradius_m = 1.2\n", "leaves the workspace"),
    ("[model]\noutput_lambda = 1.0\n", "unstable zero dynamics"),
    ("[move\n", "not valid TOML"),
    ("[optimizer]\nmemory_tol = 2\n", "optimizer.memory_tol: must be in [0, 1)"),
])
def test_cli_rejects_bad_config_and_writes_nothing(tmp_path, capsys, toml, match):
    cfg = _write(tmp_path, toml)
    out = tmp_path / "out"
    assert main(["design", "--config", str(cfg), "--out", str(out), "--quiet"]) == 2
    assert match in capsys.readouterr().err
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir()] == ["c.toml"]


def test_missing_config_file(tmp_path, capsys):
    assert main(["design", "--config", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_unknown_preset(tmp_path, capsys):
    assert main(["design", "--preset", "nope", "--out", str(tmp_path / "o")]) == 2
    assert "unknown preset 'nope'" in capsys.readouterr().err
