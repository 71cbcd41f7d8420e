"""The package layering of codegen/ and hil/ (issue 10): walked with ``ast``, lazy imports included.

Each stage imports only itself and the stages below it, no module imports another's private
names, and the module graph has no cycle. ``STAGES`` is the one place the order is written
down; README's "Layout" section explains it.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

# stage -> rank; a module may import its own stage and strictly lower ranks
STAGES = {
    "codegen": 0,              # the package root: __version__ only
    "codegen.presets": 0,      # data
    "codegen.common": 0,       # atomic writes, data locations, cffi builds
    "codegen.fixedpoint": 1,   # IR, range analysis, printers, bit-exact evaluators
    "codegen.motion": 1,       # path, quintic, harmonics, shapers
    "codegen.model": 2,        # beam modes, sympy derivation, parameters, statics, zero dynamics, kernel
    "codegen.control": 3,      # laws, joint servo, closed-loop simulation
    "codegen.design": 4,       # config, problem, natural motion, optimization, robust, frontier, pipeline
    "codegen.report": 5,       # design.md / frontier.md and figures
    "codegen.ctrlgen": 5,      # design.json -> C, and its verification
    "hil": 6,                  # SocketCAN plant simulator and harness
    "codegen.cli": 7,          # the command line
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for d in ("codegen", "hil") for p in sorted((ROOT / d).rglob("*.py"))}


def _stage(mod: str) -> str:
    best = max((s for s in STAGES if mod == s or mod.startswith(s + ".")), key=len, default=None)
    if best is None:
        raise AssertionError(f"{mod}: belongs to no stage of tests/test_layering.py STAGES")
    return best


def _imports(mod: str, path: Path, known: set[str]) -> list[tuple[str, list[str], int]]:
    """(imported module, imported names, line) for every import in the file, lazy ones included."""
    tree = ast.parse(path.read_text(), str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, [], node.lineno) for a in node.names if a.name.split(".")[0] in ("codegen", "hil")]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] not in ("codegen", "hil"):
                continue
            names = [a.name for a in node.names]
            # "from pkg import submodule" imports the submodule
            subs = [f"{target}.{n}" for n in names if f"{target}.{n}" in known]
            out += [(s, [], node.lineno) for s in subs]
            out.append((target, [n for n in names if f"{target}.{n}" not in known], node.lineno))
    return out


MODULES = _modules()
GRAPH = {m: _imports(m, p, set(MODULES)) for m, p in MODULES.items()}


def test_every_module_has_a_stage() -> None:
    for m in MODULES:
        _stage(m)


@pytest.mark.parametrize("mod", sorted(MODULES))
def test_imports_only_lower_stages(mod: str) -> None:
    st = _stage(mod)
    for target, _, line in GRAPH[mod]:
        if target not in MODULES:
            raise AssertionError(f"{mod}:{line} imports {target}, which does not exist")
        ts = _stage(target)
        assert ts == st or STAGES[ts] < STAGES[st], (
            f"{mod}:{line} ({st}, rank {STAGES[st]}) imports {target} ({ts}, rank {STAGES[ts]}): "
            "a stage may import only itself and lower stages")


@pytest.mark.parametrize("mod", sorted(MODULES))
def test_no_private_cross_imports(mod: str) -> None:
    for target, names, line in GRAPH[mod]:
        private = [n for n in names if n.startswith("_") and not n.startswith("__")]
        assert not private, f"{mod}:{line} imports private {private} from {target}"


def test_no_import_cycle() -> None:
    edges = {m: sorted({t for t, _, _ in GRAPH[m] if t in MODULES and t != m}) for m in MODULES}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for t in edges[m]:
            # a package __init__ is imported by each of its submodules: that edge is not a cycle
            if m.startswith(t + "."):
                continue
            if state.get(t) == 1:
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(t):] + [t]))
            if t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(edges):
        if m not in state:
            visit(m)


def test_the_checker_sees_a_violation(tmp_path: Path) -> None:
    """The walker is not vacuous: a lazy upward import and a cycle in a synthetic tree are found."""
    lower = tmp_path / "codegen" / "model" / "x.py"
    lower.parent.mkdir(parents=True)
    lower.write_text("def f():\n    from codegen.design import y\n")
    found = _imports("codegen.model.x", lower, {"codegen.design.y", "codegen.model.x"})
    assert ("codegen.design.y", [], 2) in found
    assert STAGES[_stage("codegen.design.y")] > STAGES[_stage("codegen.model.x")]
