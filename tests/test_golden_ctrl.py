"""Golden files of the generated controller (templates/ + codegen/ctrlgen/) from checked-in designs.

tests/fixtures/design_small/ and design_exact/ are real designs (`invctl design --config config.toml`
there: the robust structure at 1 kHz, 4 periods; the paper's exact law at 2 kHz, 6 periods), so
these tests need no design run. The state machine's golden trace (tests/ctrl_trace.py) pins the
behaviour of the static C in firmware_c/controller/ on both structures. ``pytest --update-golden`` rewrites
tests/golden/ after an intended change to the generator; regenerate the fixture after a change to
design.json's schema (codegen/design/schema.py).
"""
from __future__ import annotations

from pathlib import Path

import pytest

from codegen.ctrlgen.emit import CONTROLLER_FILES
from codegen.fixedpoint.cverify import RUNTIME_FILES as RUNTIME

from .ctrl_trace import q_start_of, trace
from .fixture_designs import FIXTURES, fixture_design
from .golden_files import check_golden

CASES = {
    "ctrl_robust_q31": ("design_small", []),
    "ctrl_robust_float32": ("design_small", ["--numeric", "float32"]),
    "ctrl_robust_q31_cortex_m4_safe_zero": ("design_small", ["--target", "cortex-m4", "--safe-torque", "zero"]),
    "ctrl_exact_q31": ("design_exact", []),
    "ctrl_exact_float32_safe_zero": ("design_exact", ["--numeric", "float32", "--safe-torque", "zero"]),
}
# copies of the repository's own C (firmware_c/runtime/ and firmware_c/controller/), not generated
STATIC = set(RUNTIME) | set(CONTROLLER_FILES)


def generate(case: str, tmp_path: Path) -> Path:
    fixture, args = CASES[case]
    return fixture_design(tmp_path, fixture, *args) / "c"


@pytest.mark.parametrize("case", sorted(CASES))
def test_generated_controller_matches_golden(case, tmp_path, update_golden):
    c = generate(case, tmp_path)
    files = {p.name: p.read_text() for p in sorted(c.iterdir()) if p.name not in STATIC}
    assert STATIC <= {p.name for p in c.iterdir()}
    check_golden(case, files, update_golden)


@pytest.mark.parametrize("case", ["ctrl_robust_q31", "ctrl_exact_q31", "ctrl_exact_float32_safe_zero"])
def test_state_machine_trace_matches_golden(case, tmp_path, update_golden):
    """Every output and the whole controller state along a seeded walk of starts, faults, enables,
    gaps and bad sensors; the walk reaches every state on each structure."""
    c = generate(case, tmp_path)
    text = trace(c, q_start_of(FIXTURES / CASES[case][0]))
    for state in ("IDLE", "MOVE", "FAULT"):
        assert sum(int(m) for m in __import__("re").findall(state + r"=(\d+)", text)) > 100, (state, text)
    check_golden("trace_" + case, {"trace.txt": text}, update_golden)
