"""The benchmarks are not run by the suite (they take minutes), so their imports are checked here:
every ``from codegen... import NAME`` / ``from hil... import NAME`` in a benchmark, also inside
functions, must name something that exists (two benchmarks imported a helper that a refactor had
folded into ``ArmModel.residual_deflection_m``, and failed only when run)."""
from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

BENCH = sorted((Path(__file__).resolve().parent.parent / "benchmarks").glob("*.py"))


def _imports(path: Path):
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 \
                and node.module.split(".")[0] in ("codegen", "hil"):
            yield node.lineno, node.module, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] in ("codegen", "hil"):
                    yield node.lineno, a.name, []


@pytest.mark.parametrize("path", BENCH, ids=[p.name for p in BENCH])
def test_benchmark_imports_resolve(path):
    found = list(_imports(path))
    for line, module, names in found:
        mod = importlib.import_module(module)
        for n in names:
            assert hasattr(mod, n) or importlib.util.find_spec(f"{module}.{n}") is not None, (
                f"{path.name}:{line}: {module} has no {n}")


def test_every_benchmark_is_checked():
    assert len(BENCH) >= 7 and all(any(True for _ in _imports(p)) for p in BENCH if p.name != "robust_config.py")
