"""Mode counts other than 3+3 end to end (issue 10): a 2+2-mode arm through design, generate, verify
and lock-step HIL, as a user runs them (the CLI), on the default robust structure.

A short move keeps it cheap; the mode count is what differs from every other test design.
"""
from __future__ import annotations

import json

import pytest

from codegen.cli import main
from codegen.ctrlgen.manifest import load_manifest

from .cli_designs import design_from_config

# 2 kHz (the preset's rate): at 1 kHz the 2+2 arm's servo finds no derivative gain that the corner plants
# keep stable with 2 ticks of delay (design refuses it, naming the bandwidth); a short move keeps it cheap
# (2 periods: the preset's harmonics k = 0.5, 1, 2.5 need an even count)
CONFIG = ('[model.link1]\ndamping_ratio = [0.01, 0.01]\n[model.link2]\ndamping_ratio = [0.01, 0.01]\n'
          '[control]\nstructure = "robust"\n'
          '[move]\nperiods = 2\nhold_s = 1.0\n')


@pytest.fixture(scope="module")
def design_dir(tmp_path_factory):
    out = design_from_config(tmp_path_factory, "modes_2x2", CONFIG)
    assert main(["generate", str(out), "--quiet"]) == 0
    return out


def test_design_and_manifest_have_two_modes_per_link(design_dir):
    d = json.loads((design_dir / "design.json").read_text())
    assert len(d["model"]["q_start"]) == 6 and d["control"]["structure"] == "robust"
    m = load_manifest(design_dir / "c")
    assert m.n_modes == (2, 2) and m.nx == 6
    assert m.coordinate_names == ("phi1", "phi2", "d11", "d12", "d21", "d22")
    assert "#define IVC_N_JOINTS 2" in (design_dir / "c" / "ivc_ctrl.h").read_text()


def test_verify_passes(design_dir):
    assert main(["verify", str(design_dir), "--no-mismatch", "--quiet"]) == 0
    v = json.loads((design_dir / "verify.json").read_text())
    assert v["ok"] and all(v["checks"].values())


@pytest.mark.hil
def test_lockstep_hil(design_dir):
    assert main(["hil", str(design_dir), "--quiet"]) == 0
    r = json.loads((design_dir / "hil" / "hil.json").read_text())
    assert r["mode"] == "lockstep" and r["first_fault"] is None and r["error"] is None
    assert r["state_changes"][-1][1] == "HOLD" and r["frames"]["missing_replies"] == 0
    assert r["log_check"]["failures"] == []
    # the plant simulator ran the 2+2-mode model: its residual is within 3 dB of the design's
    assert abs(r["closed_loop"]["db_vs_design"]) <= 3.0
