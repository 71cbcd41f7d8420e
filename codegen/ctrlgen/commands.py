"""CLI glue for ``invctl generate`` and ``invctl verify``."""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict
from pathlib import Path

from codegen.ctrlgen.spec import GenerateError

OPTIONS_FILE = "generate.json"


def generate(design_dir: str, out: str | None, opts, say) -> tuple[Path, dict, object, dict | None]:
    """Write the controller; also the Cortex-M4 estimate (or why it was skipped) for a cortex-m4 target."""
    from codegen.ctrlgen.emit import render_all, write_output
    from codegen.ctrlgen.generate import build_controller
    c = build_controller(design_dir, opts, say)
    files = render_all(c)
    files[OPTIONS_FILE] = json.dumps({"options": asdict(c.opts), "design_sha256": c.spec.design_hash,
                                      "structure": c.structure, "op_counts": c.info["op_counts"]}, indent=1, sort_keys=True) + "\n"
    out_dir = Path(out) if out else Path(design_dir) / "c"
    write_output(files, out_dir)
    if c.opts.target == "cortex-m4":
        c.info["m4_budget"] = _m4_budget(c, files, out_dir, say)
    return out_dir, c.info["op_counts"], c.opts, c.info.get("m4_budget")


def _m4_budget(c, files: dict, out_dir: Path, say) -> dict:
    """The emulator's estimate for a Cortex-M4 generate; without the emulator or the cross compiler a
    note naming what is missing (the sources are written either way)."""
    from codegen.common.cbuild import BuildError
    from codegen.ctrlgen.target_m4 import TargetError
    from codegen.ctrlgen.verify_m4 import budget_estimate
    say("cortex-m4: estimating cycles per step in the emulator")
    try:
        return budget_estimate(c, files, out_dir)
    except (BuildError, TargetError) as e:
        return {"skipped": str(e).splitlines()[0]}


def _fresh_controller(design_dir: str, c_dir: str | None, say):
    """The controller of DESIGN_DIR/c's generate.json options, checked against the sources there."""
    from codegen.ctrlgen.emit import render_all
    from codegen.ctrlgen.generate import Options, build_controller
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
    return c, files


def sources_sha256(files: dict[str, str]) -> str:
    """Fingerprint of a generated controller's files (names and texts): which C a verify.json record
    verified, so that plain verify and ``--target`` keep each other's record only for the same C."""
    h = hashlib.sha256()
    for name in sorted(files):
        h.update(name.encode() + b"\0" + files[name].encode() + b"\0")
    return h.hexdigest()


def _read_doc(path: Path) -> dict:
    """An existing verify.json as a dict; {} when absent or unreadable (then it is replaced, not merged)."""
    try:
        doc = json.loads(path.read_text()) if path.is_file() else {}
    except json.JSONDecodeError:
        doc = {}
    return doc if isinstance(doc, dict) else {}


def _write_json(path: Path, res: dict) -> None:
    tmp = path.with_name("." + path.name + ".tmp")
    tmp.write_text(json.dumps(res, indent=1, sort_keys=True) + "\n")
    tmp.replace(path)


def verify(design_dir: str, c_dir: str | None, say, sanitize: bool = True, mismatch: bool | None = None) -> dict:
    """Full verification -> DESIGN_DIR/verify.json.  ``mismatch``: run the mismatch grid (default:
    robust designs only; the exact law faults on any perturbed plant, see the README)."""
    from codegen.ctrlgen import verify as v
    from codegen.ctrlgen import verify_robust as vr
    c, files = _fresh_controller(design_dir, c_dir, say)
    if c.structure == "robust":
        res = vr.verify(c, files, say, sanitize=sanitize, mismatch=True if mismatch is None else mismatch)
    else:
        res = v.verify(c, files, say, sanitize=sanitize)
        if mismatch:
            rows, summary = vr.mismatch_grid(c, v.build(files), say)
            res["mismatch"], res["mismatch_summary"] = rows, summary
            res["checks"].update({"mismatch_all_stable": summary["all_stable"],
                                  "mismatch_none_faulted": summary["none_faulted"],
                                  "mismatch_end_error_below_bound": summary["end_error_within_bound"]})
            res["ok"] = all(res["checks"].values())
    res["sources_sha256"] = sources_sha256(files)
    path = Path(design_dir) / "verify.json"
    m4 = _read_doc(path).get("cortex_m4")
    if isinstance(m4, dict):
        if m4.get("sources_sha256") == res["sources_sha256"]:
            res["cortex_m4"] = m4          # the emulator's record of this same C stays
        else:
            say("verify.json: the cortex_m4 record was of other sources and is dropped "
                "(run 'invctl verify DIR --target cortex-m4' again)")
    _write_json(path, res)
    return res


def verify_target(design_dir: str, c_dir: str | None, target: str, say) -> dict:
    """``invctl verify --target cortex-m4``: both numerics in the Cortex-M4 emulator; the result goes
    into DESIGN_DIR/verify.json as ``cortex_m4``; the rest of an existing verify.json is kept unless it records
    other sources (``sources_sha256``). Plain :func:`verify` keeps a ``cortex_m4`` record of the same sources."""
    from codegen.ctrlgen.verify_m4 import verify_target as run
    if target != "cortex-m4":
        raise GenerateError(f"--target: only cortex-m4 is emulated, got {target!r}")
    c, files = _fresh_controller(design_dir, c_dir, say)
    cdir = Path(c_dir) if c_dir else Path(design_dir) / "c"
    res = run(design_dir, c, files, cdir, say)
    res["sources_sha256"] = sources_sha256(files)
    path = Path(design_dir) / "verify.json"
    doc = _read_doc(path)
    if doc.get("sources_sha256", res["sources_sha256"]) != res["sources_sha256"]:
        say("verify.json: the host verification there was of other sources and is dropped "
            "(run 'invctl verify DIR' again)")
        doc = {}
    doc["cortex_m4"] = res
    _write_json(path, doc)
    return res


def verify_plant(design_dir: str, c_dir: str | None, plant: str, say) -> dict:
    """``invctl verify --plant``: the C closed loop on one perturbed plant -> DESIGN_DIR/verify_plant.json.
    The plant string is parsed first: a bad one raises GenerateError and writes nothing."""
    from codegen.ctrlgen import verify as v
    from codegen.ctrlgen import verify_robust as vr
    from codegen.ctrlgen.plants import parse_plant
    ps = parse_plant(plant)
    c, files = _fresh_controller(design_dir, c_dir, say)
    say(f"closed loop on the plant {plant!r} ({c.structure} structure)")
    res = {"structure": c.structure, "numeric": c.opts.numeric, "design_sha256": c.spec.design_hash,
           "plant": vr.plant_result(c, v.build(files), ps)}
    # computed torque on the same plant and loop (robust structure; the kernel's float loop, as the
    # mismatch grid's rows): what the C's residual there is measured against
    ct = vr.computed_torque_peaks(c, [ps])[0]
    if ct is not None:
        pk = res["plant"]["peak_beam_deflection_m"]
        res["plant"]["computed_torque_peak_beam_deflection_m"] = ct
        res["plant"]["below_computed_torque_db"] = 20 * math.log10(ct / pk) if pk > 0 else None
    res["ok"] = res["plant"]["ok"]
    _write_json(Path(design_dir) / "verify_plant.json", res)
    return res


def print_ops(op_counts: dict, file=None) -> None:
    total = sum(v for k, v in op_counts.items() if k not in ("input", "const"))
    print("law op counts: " + ", ".join(f"{k}={v}" for k, v in op_counts.items()) + f" (arithmetic total {total})",
          file=file)
