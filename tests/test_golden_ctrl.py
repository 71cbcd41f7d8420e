"""Golden files of the generated controller (templates/ + codegen/ctrlgen/) from a checked-in design.

tests/fixtures/design_small/ is a real design (`invctl design --config config.toml` there: the robust
structure at 1 kHz, 4 periods), so these tests need no design run. ``pytest --update-golden`` rewrites
tests/golden/ after an intended change to the generator; regenerate the fixture after a change to
design.json's schema (codegen/design/schema.py).
"""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from codegen.cli import main
from codegen.fixedpoint.cverify import RUNTIME_FILES as RUNTIME

from .golden_files import check_golden

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "design_small"

CASES = {
    "ctrl_robust_q31": [],
    "ctrl_robust_float32": ["--numeric", "float32"],
    "ctrl_robust_q31_cortex_m4_safe_zero": ["--target", "cortex-m4", "--safe-torque", "zero"],
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_generated_controller_matches_golden(case, tmp_path, update_golden):
    d = tmp_path / "design"
    d.mkdir()
    shutil.copy(FIXTURE / "design.json", d / "design.json")
    assert main(["generate", str(d), "--out", str(tmp_path / "c"), "--quiet", *CASES[case]]) == 0
    # the runtime copies (firmware_c/runtime/) are the repository's own files, not generated
    files = {p.name: p.read_text() for p in sorted((tmp_path / "c").iterdir()) if p.name not in RUNTIME}
    assert set(RUNTIME) <= {p.name for p in (tmp_path / "c").iterdir()}
    check_golden(case, files, update_golden)
