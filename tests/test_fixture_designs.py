"""The checked-in designs are what the pipeline writes today: each fixture's config.toml designed
again gives its design.json (the wall-time field aside), and the artifact the pipeline wrote reads
back into the same JSON. This is also the pipeline's end-to-end test on both structures at non-preset
settings (1 and 2 kHz, 4 and 6 periods; `invctl design` itself, report and figures included, is
tests/test_design.py::test_cli_design_writes_all_outputs); ``pytest --update-golden`` rewrites the
fixtures after an intended change."""
from __future__ import annotations

import json

import pytest

from codegen.design.artifact import DesignArtifact
from codegen.design.config import load_config
from codegen.design.pipeline import design

from .fixture_designs import DESIGNS, FIXTURES, TIMING_FIELDS


def _without_timing(doc: dict) -> dict:
    doc = json.loads(json.dumps(doc))
    for path in TIMING_FIELDS:
        node = doc
        for key in path[:-1]:
            node = node[key]
        node.pop(path[-1])
    return doc


def _differences(a, b, where: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = [f"{where}.{k}: only in one" for k in sorted(set(a) ^ set(b))]
        for k in sorted(set(a) & set(b)):
            out += _differences(a[k], b[k], f"{where}.{k}")
        return out
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _differences(x, y, f"{where}[{i}]")]
    return [] if a == b else [f"{where}: {a!r} != {b!r}"]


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
    diffs = _differences(_without_timing(fresh), _without_timing(json.loads(path.read_text())))
    assert not diffs, f"{path} is stale (pytest --update-golden rewrites it):\n" + "\n".join(diffs[:20])
