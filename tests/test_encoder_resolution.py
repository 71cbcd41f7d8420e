"""Encoders up to the limit of 2^32 counts per revolution run the whole chain.

A 24-bit motor encoder through the preset's 1:50 gear is 838,860,800 counts per joint revolution (the
preset's); a 26-bit one, the finest servo motors now carry, is 3,355,443,200, which the old limit of 2^30
refused. The counts are int32 in the C and on the bus, so 2^32 per revolution is the most that still
holds every joint angle in (-pi, pi); the same limit holds in the config, design.json, the manifest and
``--plant``, the generated C on the finest counts is bit-exact with its Python model, and a path whose
counts would leave int32 is refused by name.
"""
from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from codegen.cli import main
from codegen.ctrlgen.plants import parse_plant
from codegen.ctrlgen.robust import COUNT_MAX, check_counts_fit
from codegen.ctrlgen.spec import GenerateError
from codegen.design.config import ConfigError, config_from_dict
from codegen.model.params import ENCODER_MAX_COUNTS_PER_REV

from .fixture_designs import FIXTURES

COUNTS_26_BIT_MOTOR = 2**26 * 50          # the finest motor encoder through the preset's gear


def test_plant_encoder_limit_is_the_configs():
    top = ENCODER_MAX_COUNTS_PER_REV
    assert top == 2**32
    assert parse_plant(f"encoder_counts_per_rev={top}").encoder_counts_per_rev == top
    with pytest.raises(GenerateError, match=r"encoder_counts_per_rev must be in \[16, 2\^32\]"):
        parse_plant(f"encoder_counts_per_rev={top + 1}")
    assert config_from_dict({"sensors": {"encoder_counts_per_rev": top}}).sensors.encoder_counts_per_rev == top
    with pytest.raises(ConfigError, match=r"sensors.encoder_counts_per_rev.*\[16, 2\^32\]"):
        config_from_dict({"sensors": {"encoder_counts_per_rev": top + 1}})


@pytest.mark.parametrize("joint", [0, 1])
@pytest.mark.parametrize("field", ["enc", "enc_prev"])
def test_counts_leaving_int32_are_refused_by_joint(joint, field):
    spec = SimpleNamespace(encoder_counts_per_rev=2**32)
    smp = {f"{f}{j}": np.array([-1.0e6, 2.0e8]) for f in ("enc", "enc_prev") for j in range(2)}
    check_counts_fit(spec, smp)
    smp[f"{field}{joint}"] = np.array([0.0, -(COUNT_MAX + 2.0)])      # -2^31 - 1: past int32's bottom
    with pytest.raises(GenerateError, match=rf"joint {joint + 1} reaches -?3.14\d* rad.*leave int32"):
        check_counts_fit(spec, smp)


@pytest.mark.parametrize("counts, macro", [(2**32, "UINT64_C(4294967296)")], ids=["2^32"])
def test_finest_encoder_design_generates_bit_exact_c(tmp_path, counts, macro):
    """At the limit (above 26-bit motor encoders through the gear), where the count's macro needs 64 bits."""
    assert counts >= COUNTS_26_BIT_MOTOR
    cfg = tmp_path / "c.toml"
    cfg.write_text((FIXTURES / "design_small" / "config.toml").read_text()
                   + f"\n[sensors]\nencoder_counts_per_rev = {counts}\n")
    d = tmp_path / "d"
    assert main(["design", "--config", str(cfg), "--out", str(d), "--quiet"]) == 0
    assert json.loads((d / "design.json").read_text())["control"]["encoder_counts_per_rev"] == counts
    assert main(["generate", str(d), "--quiet"]) == 0
    assert f"#define IVC_ENCODER_COUNTS_PER_REV {macro}" in (d / "c" / "ivc_ctrl.h").read_text()
    main(["verify", str(d), "--no-mismatch", "--quiet"])
    res = json.loads((d / "verify.json").read_text())
    assert res["checks"]["bit_exact"], res["checks"]
    assert res["checks"]["closed_loop_deflection_within_3db_of_design"], res["checks"]
    assert res["checks"]["in_envelope_no_saturation"], res["checks"]
