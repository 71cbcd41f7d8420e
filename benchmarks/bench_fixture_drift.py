"""How far the checked-in designs move when designed again here: per top-level field of design.json,
the largest relative difference of a number, and the fields that differ otherwise.

    python benchmarks/bench_fixture_drift.py [--rev REV] [NAME ...]

Designs each fixture's config.toml (tests/fixtures/NAME) with the code this script imports (the
repository it lives in, or the current directory's when run as ``python -m`` there) and compares
with that fixture's design.json: the working tree's, or commit REV's (``git show``). The host the
fixture was written on is printed from REV's tests/fixtures/HOST.json where it has one.

The cross-host drift in tests/test_fixture_designs.py's docstring is this, run with the code of
the commit whose fixtures came from the other host: ``git worktree add /tmp/w 5114aa1 && cd /tmp/w
&& cp /path/to/benchmarks/bench_fixture_drift.py benchmarks/ && python
benchmarks/bench_fixture_drift.py --rev 5114aa1`` (its fixtures were written on an Intel Rocket
Lake; run on an AMD Zen 3).
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

DESIGNS = ("design_small", "design_robust", "design_exact")


def _walk(a, b, where: str = ""):
    """(path, a, b) of every leaf where a and b differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                yield f"{where}.{k}", a.get(k), b.get(k)
            else:
                yield from _walk(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            yield from _walk(x, y, f"{where}[{i}]")
    elif a != b:
        yield where, a, b


def _fixture_text(rev: str | None, rel: str) -> str:
    if rev is None:
        return (ROOT / rel).read_text()
    try:
        return subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:{rel}"], check=True, capture_output=True,
                              text=True).stdout
    except subprocess.CalledProcessError as e:
        sys.exit(f"bench_fixture_drift: git show {rev}:{rel} failed: {e.stderr.strip()}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", help="compare with this commit's fixture design.json (default: the working tree's)")
    ap.add_argument("names", nargs="*", default=list(DESIGNS))
    a = ap.parse_args()
    bad = [n for n in a.names if n not in DESIGNS]
    if bad:
        sys.exit(f"bench_fixture_drift: no fixture design {', '.join(bad)} (have {', '.join(DESIGNS)})")
    from codegen.common.cbuild import host_arch_flags
    import tomllib

    from codegen.design.config import config_from_dict
    from codegen.design.pipeline import design
    try:
        host = json.loads(_fixture_text(a.rev, "tests/fixtures/HOST.json"))
    except (SystemExit, json.JSONDecodeError, FileNotFoundError):
        host = "not recorded"
    print(f"fixtures of {a.rev or 'the working tree'} (written on: {host}); this host {' '.join(host_arch_flags())}")
    for name in a.names:
        # named as load_config names it (the file's stem), so the design.json's preset field compares
        cfg = config_from_dict(tomllib.loads(_fixture_text(a.rev, f"tests/fixtures/{name}/config.toml")), name="config")
        fresh = json.loads(json.dumps(design(cfg).to_json(), allow_nan=False))
        old = json.loads(_fixture_text(a.rev, f"tests/fixtures/{name}/design.json"))
        worst: dict[str, tuple[float, str, float, float]] = {}
        other: list[str] = []
        for path, x, y in _walk(fresh, old):
            if path == ".optimizer.wall_s":
                continue
            if isinstance(x, float) and isinstance(y, float) and math.isfinite(x) and math.isfinite(y):
                rel = abs(x - y) / max(abs(x), abs(y), 1e-300)
                top = path.split(".")[1].split("[")[0]
                if rel > worst.get(top, (-1.0,))[0]:
                    worst[top] = (rel, path, x, y)
            else:
                other.append(f"{path}: {x!r} != {y!r}")
        print(f"{name}: {'identical' if not worst and not other else 'differs'}")
        for top, (rel, path, x, y) in sorted(worst.items(), key=lambda kv: -kv[1][0]):
            print(f"  {top:28s} {rel:9.2e}  {path}: {x!r} (here) vs {y!r}")
        for line in other[:10]:
            print(f"  not a number: {line[:160]}")


if __name__ == "__main__":
    main()
