"""The checked-in designs are what the pipeline writes today: each fixture's config.toml designed
again gives its design.json (the wall-time field aside), and the artifact the pipeline wrote reads
back into the same JSON. This is also the pipeline's end-to-end test on both structures at non-preset
settings (1 and 2 kHz, 4 and 6 periods; `invctl design` itself, report and figures included, is
tests/test_design.py::test_cli_design_writes_all_outputs); ``pytest --update-golden`` rewrites the
fixtures after an intended change.

To the bit only on the host that wrote them (``fixtures/HOST.json``: the kernel's ``-march`` name and
the numpy and scipy versions). numpy's transcendental loops and OpenBLAS pick their code by CPU
(AVX-512 or not), so another CPU moves the last bits of the static pose or a reference sample, and
the robust structure's quantized encoders turn that into encoder counts that flip a tick earlier or
later: the natural-motion frequency moves by ~1e-4, and residual figures by a few per cent (measured
between the Intel Rocket Lake host that wrote the fixtures first and an AMD Zen 3 one). On another
host the design must agree within those bounds (``_close``), which still catches every change of
method, config handling or structure."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import scipy

from codegen.design.artifact import DesignArtifact
from codegen.design.config import load_config
from codegen.design.pipeline import design

from codegen.common.cbuild import host_arch_flags

from .fixture_designs import DESIGNS, FIXTURES, TIMING_FIELDS

HOST_FILE = FIXTURES / "HOST.json"
#: across hosts: relative tolerance of a number, and of a list's entries against the list's largest
CROSS_HOST_RTOL = 0.1
CROSS_HOST_LIST_ATOL = 1e-4
#: optimizer bookkeeping that may differ across hosts (the chord loop stops an iteration earlier or later)
CROSS_HOST_FREE = (("optimizer", "simulations"), ("optimizer", "iterations"), ("optimizer", "history"))


def host() -> dict:
    return {"march": " ".join(host_arch_flags()), "numpy": np.__version__, "scipy": scipy.__version__}


def _without_timing(doc: dict) -> dict:
    return _drop(doc, TIMING_FIELDS)


def _drop(doc: dict, paths) -> dict:
    doc = json.loads(json.dumps(doc))
    for path in paths:
        node = doc
        for key in path[:-1]:
            node = node.get(key, {})
        node.pop(path[-1], None)
    return doc


def _differences(a, b, where: str = "", close: bool = False, scale: float | None = None) -> list[str]:
    """Every place ``a`` and ``b`` differ: exactly, or with ``close`` within the cross-host
    tolerances (equal structure, strings, booleans and integers; floats within CROSS_HOST_RTOL, a
    list's floats also within CROSS_HOST_LIST_ATOL of its largest entry: an amplitude 1e-7 next to
    0.2 is that list's noise, not a design change)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = [f"{where}.{k}: only in one" for k in sorted(set(a) ^ set(b))]
        for k in sorted(set(a) & set(b)):
            out += _differences(a[k], b[k], f"{where}.{k}", close)
        return out
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        nums = [abs(v) for v in a + b if isinstance(v, float) and math.isfinite(v)]
        sc = max(nums) if nums and len(nums) == len(a) + len(b) else None
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _differences(x, y, f"{where}[{i}]", close, sc)]
    if close and isinstance(a, float) and isinstance(b, float):
        tol = CROSS_HOST_RTOL * max(abs(a), abs(b)) + (CROSS_HOST_LIST_ATOL * scale if scale else 1e-15)
        return [] if abs(a - b) <= tol else [f"{where}: {a!r} != {b!r} (beyond the cross-host tolerance)"]
    return [] if a == b else [f"{where}: {a!r} != {b!r}"]


def _close(a, b) -> list[str]:
    return _differences(a, b, close=True)


@pytest.mark.design
@pytest.mark.parametrize("name", DESIGNS)
def test_fixture_is_what_the_pipeline_writes(name, update_golden):
    res = design(load_config(FIXTURES / name / "config.toml"))
    text = json.dumps(res.to_json(), indent=2, allow_nan=False) + "\n"      # as write_design writes it
    fresh = json.loads(text)
    # the written design.json (res.summary) reads back into the same artifact and the same JSON
    assert res.summary == res.artifact.to_json()
    assert json.dumps(DesignArtifact.from_json(fresh).to_json(), sort_keys=True) == json.dumps(fresh, sort_keys=True)
    path = FIXTURES / name / "design.json"
    if update_golden:
        path.write_text(text)
        HOST_FILE.write_text(json.dumps(host(), indent=2) + "\n")
    new, old = _without_timing(fresh), _without_timing(json.loads(path.read_text()))
    written_on = json.loads(HOST_FILE.read_text())
    if written_on == host():
        diffs = _differences(new, old)
    else:
        diffs = _close(_drop(new, CROSS_HOST_FREE), _drop(old, CROSS_HOST_FREE))
    assert not diffs, (f"{path} is stale (pytest --update-golden rewrites it; written on {written_on}, this host "
                       f"{host()}):\n" + "\n".join(diffs[:20]))


def test_the_cross_host_comparison_catches_design_changes():
    """What _close lets through (a list's noise, a few per cent) and what it does not."""
    base = {"a": 1.0e-8, "v": [0.2, -0.1, 3e-8], "n": 3, "s": "x"}
    assert _close(base, {"a": 1.05e-8, "v": [0.2001, -0.1, -2e-7], "n": 3, "s": "x"}) == []
    assert _close(base, {**base, "a": 2.0e-8})                     # a residual twice as large
    assert _close(base, {**base, "v": [0.2, -0.1, 1e-4]})          # an amplitude that matters
    assert _close(base, {**base, "n": 4}) and _close(base, {**base, "s": "y"})
    assert _close(base, {**base, "v": [0.2, -0.1]})                # another harmonic count
    assert _close(base, {k: v for k, v in base.items() if k != "s"})


def test_the_host_file_names_what_the_bits_depend_on():
    written_on = json.loads(HOST_FILE.read_text())
    assert set(written_on) == {"march", "numpy", "scipy"} and written_on["march"].startswith("-march=")
    assert Path(FIXTURES / "HOST.json").is_file()
