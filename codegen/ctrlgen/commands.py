"""CLI glue for ``invctl generate`` and ``invctl verify``."""
from __future__ import annotations

import json
import sys
from dataclasses import asdict
from pathlib import Path

from .spec import GenerateError

OPTIONS_FILE = "generate.json"


def generate(design_dir: str, out: str | None, opts, say) -> tuple[Path, dict]:
    from .emit import render_all, write_output
    from .generate import build_controller
    c = build_controller(design_dir, opts, say)
    files = render_all(c)
    files[OPTIONS_FILE] = json.dumps({"options": asdict(c.opts), "design_sha256": c.spec.design_hash,
                                      "structure": c.structure, "op_counts": c.info["op_counts"]}, indent=1, sort_keys=True) + "\n"
    out_dir = Path(out) if out else Path(design_dir) / "c"
    write_output(files, out_dir)
    return out_dir, c.info["op_counts"], c.opts


def verify(design_dir: str, c_dir: str | None, say, sanitize: bool = True) -> dict:
    from .emit import render_all
    from .generate import Options, build_controller
    from . import verify as v
    from codegen.atomic import atomic_directory  # noqa: F401  (verify.json written atomically below)
    cdir = Path(c_dir) if c_dir else Path(design_dir) / "c"
    of = cdir / OPTIONS_FILE
    if not of.is_file():
        raise GenerateError(f"{of} not found: run 'invctl generate {design_dir}' first")
    known = set(Options.__dataclass_fields__)
    opts = Options(**{k: v for k, v in json.loads(of.read_text())["options"].items() if k in known})
    c = build_controller(design_dir, opts, say)
    files = render_all(c)
    stale = [n for n, t in files.items() if not (cdir / n).is_file() or (cdir / n).read_text() != t]
    if stale:
        raise GenerateError(f"generated sources in {cdir} differ from the design ({', '.join(stale)}): regenerate")
    res = v.verify(c, files, say, sanitize=sanitize)
    tmp = Path(design_dir) / ".verify.json.tmp"
    tmp.write_text(json.dumps(res, indent=1, sort_keys=True) + "\n")
    tmp.replace(Path(design_dir) / "verify.json")
    return res


def print_ops(op_counts: dict, file=None) -> None:
    total = sum(v for k, v in op_counts.items() if k not in ("input", "const"))
    print("law op counts: " + ", ".join(f"{k}={v}" for k, v in op_counts.items()) + f" (arithmetic total {total})",
          file=file)
