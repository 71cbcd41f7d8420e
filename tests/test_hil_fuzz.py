"""Short libFuzzer runs (5 s each) of the node harness linked with a generated q31 controller.

`make fuzz` runs the same harness for long.  INVCTL_TEST_DESIGN_DIR may name an existing
design directory with DESIGN_DIR/c generated instead of the exact fixture.
"""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from hil import fuzz

from .fixture_designs import fixture_design

SHORT_S = 5


@pytest.fixture(scope="module")
def design_dir(tmp_path_factory):
    """The exact law's controller (tests/fixtures/design_exact): the 16-state frame, the larger input space."""
    given = os.environ.get("INVCTL_TEST_DESIGN_DIR")
    if given:
        return Path(given)
    return fixture_design(tmp_path_factory.mktemp("design_exact"), "design_exact")


@pytest.fixture(scope="module")
def clang():
    try:
        return fuzz.find_clang()
    except fuzz.FuzzBuildError as e:
        pytest.fail(str(e))


def test_short_fuzz_run_finds_nothing(design_dir, clang, tmp_path):
    fb = fuzz.build_fuzzer(design_dir, tmp_path / "build", cc=clang)
    res = fuzz.run_fuzzer(fb, SHORT_S, tmp_path / "run", seed=1)
    print(f"\nfuzz {SHORT_S} s: {res['stats']}")
    assert res["rc"] == 0 and res["findings"] == [], res["log_tail"]
    assert int(res["stats"]["number_of_executed_units"]) > 500


@pytest.fixture(scope="module")
def robust_dir(tmp_path_factory):
    """The robust structure's controller (tests/fixtures/design_robust, 6 periods at 2 kHz)."""
    return fixture_design(tmp_path_factory.mktemp("design_robust"), "design_robust")


def test_short_fuzz_run_of_the_robust_controller_finds_nothing(robust_dir, clang, tmp_path):
    """The default structure under the same invariants: FAULT torques are one ramp step toward a
    pose-table hold torque, no torque beyond the limits, FAULT left only through ENABLE."""
    fb = fuzz.build_fuzzer(robust_dir, tmp_path / "build", cc=clang)
    assert fb.seed_offsets == 2
    res = fuzz.run_fuzzer(fb, SHORT_S, tmp_path / "run", seed=2)
    print(f"\nfuzz robust {SHORT_S} s: {res['stats']}")
    assert res["rc"] == 0 and res["findings"] == [], res["log_tail"]
    assert int(res["stats"]["number_of_executed_units"]) > 500
    # live here too: the robust law's commands outside FAULT are reached (encoder counts near the start)
    fb = fuzz.build_fuzzer(robust_dir, tmp_path / "planted", cc=clang,
                           extra_cflags=("-DIVC_FUZZ_U_MIN=1", "-DIVC_FUZZ_U_MAX=0"))
    res = fuzz.run_fuzzer(fb, 15, tmp_path / "run_planted", seed=1)
    assert res["rc"] != 0 and any("outside the controller's output range" in v for v in res["violations"]), \
        res["violations"]


def test_harness_catches_a_planted_violation(design_dir, clang, tmp_path):
    """The invariants are live: with the allowed torque range made empty the fuzzer must report the
    first command outside FAULT (a harness that checks nothing would pass the run above)."""
    fb = fuzz.build_fuzzer(design_dir, tmp_path / "build", cc=clang,
                           extra_cflags=("-DIVC_FUZZ_U_MIN=1", "-DIVC_FUZZ_U_MAX=0"))
    res = fuzz.run_fuzzer(fb, 15, tmp_path / "run", seed=1)
    assert res["rc"] != 0 and res["findings"], res["log_tail"]
    assert any("outside the controller's output range" in v for v in res["violations"]), res["violations"]
