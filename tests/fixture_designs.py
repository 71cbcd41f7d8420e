"""The checked-in designs of tests/fixtures/ (``design_small``, ``design_robust``, ``design_exact``).

Each is what ``invctl design --config config.toml`` writes there (design.json only; the report and
figures are not needed downstream). Tests of generate, verify, the node and the HIL copy one into a
temporary directory instead of running a design; tests/test_fixture_designs.py designs each again
and checks the file is what the pipeline writes today (``pytest --update-golden`` rewrites them).
"""
from __future__ import annotations

import shutil
from pathlib import Path

from codegen.cli import main

FIXTURES = Path(__file__).resolve().parent / "fixtures"
DESIGNS = ("design_small", "design_robust", "design_exact")
#: design.json fields that measure this run's wall time, not the design
TIMING_FIELDS = (("optimizer", "wall_s"),)


def fixture_design(base: Path, name: str, *generate_args: str, generate: bool = True) -> Path:
    """BASE/design holding a copy of tests/fixtures/NAME/design.json, with ``invctl generate`` run
    there (``generate_args`` added) unless ``generate`` is false; BASE is a fresh temporary directory
    (``tmp_path``, or ``tmp_path_factory.mktemp(...)`` for a module fixture)."""
    if name not in DESIGNS:
        raise ValueError(f"no fixture design {name!r} (have {', '.join(DESIGNS)})")
    d = base / "design"
    d.mkdir()
    shutil.copy(FIXTURES / name / "design.json", d / "design.json")
    if generate:
        assert main(["generate", str(d), "--quiet", *generate_args]) == 0
    return d
