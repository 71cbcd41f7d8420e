"""Encoders up to [sensors]'s limit of 2^30 counts per revolution run the whole chain.

A 24-bit motor encoder through the preset's 1:50 gear is 838,860,800 counts per joint revolution;
the config accepted it while design.json's reader and ``--plant`` stopped at 2^28, so such a design
could not be generated. The same limit now holds everywhere, and the generated C on those counts is
bit-exact with its Python model.
"""
from __future__ import annotations

import json

import pytest

from codegen.cli import main
from codegen.ctrlgen.plants import parse_plant
from codegen.ctrlgen.spec import GenerateError

from .fixture_designs import FIXTURES

COUNTS_24_BIT_MOTOR = 2**24 * 50


def test_plant_encoder_limit_is_the_configs():
    assert parse_plant(f"encoder_counts_per_rev={2**30}").encoder_counts_per_rev == 2**30
    with pytest.raises(GenerateError, match=r"encoder_counts_per_rev must be in \[16, 2\^30\]"):
        parse_plant(f"encoder_counts_per_rev={2**30 + 1}")


def test_fine_encoder_design_generates_bit_exact_c(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text((FIXTURES / "design_small" / "config.toml").read_text()
                   + f"\n[sensors]\nencoder_counts_per_rev = {COUNTS_24_BIT_MOTOR}\n")
    d = tmp_path / "d"
    assert main(["design", "--config", str(cfg), "--out", str(d), "--quiet"]) == 0
    assert json.loads((d / "design.json").read_text())["control"]["encoder_counts_per_rev"] == COUNTS_24_BIT_MOTOR
    assert main(["generate", str(d), "--quiet"]) == 0
    assert f"{COUNTS_24_BIT_MOTOR}u" in (d / "c" / "ivc_ctrl.h").read_text()
    main(["verify", str(d), "--no-mismatch", "--quiet"])
    res = json.loads((d / "verify.json").read_text())
    assert res["checks"]["bit_exact"], res["checks"]
    assert res["checks"]["closed_loop_deflection_within_3db_of_design"], res["checks"]
