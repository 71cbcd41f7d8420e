"""design.json as a typed artifact (issue 10, item 2): one writer, one reader, errors that name the field.

The cases are generated from the checked-in design fixture: every leaf of the typed sections is
deleted or given a wrong type in turn, and the reader must either name that field (or the object
holding it) or, for a field it derives on writing, write it back unchanged.
"""
from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from codegen.design.artifact import _TYPED_KEYS, ArtifactError, DesignArtifact
from codegen.design.schema import DESIGN_SCHEMA_VERSION

FIXTURE = Path(__file__).parent / "fixtures" / "design_small" / "design.json"
# written from other fields (to_json derives them); deleting one loses nothing
DERIVED = {"generator.name", "natural_frequency_hz.relative_difference", "control.sampling",
           "harmonics[*].frequency_hz", "harmonics[*].periods"}
# optional on reading: absent means "none" (a design without strain gauges; a servo without gauges)
OPTIONAL = {"control.strain", "control.servo.strain_rate_gain", "control.servo.strain_rows"}


def canonical(d: dict) -> str:
    return json.dumps(d, sort_keys=True, allow_nan=False)


@pytest.fixture(scope="module")
def doc() -> dict:
    return json.loads(FIXTURE.read_text())


def leaves(d, prefix=""):
    """(dotted path, parent, key) of every scalar or numeric-list leaf."""
    items = d.items() if isinstance(d, dict) else enumerate(d)
    for k, v in items:
        path = f"{prefix}.{k}" if isinstance(d, dict) and prefix else (str(k) if isinstance(d, dict) else f"{prefix}[{k}]")
        if isinstance(v, dict) or (isinstance(v, list) and v and isinstance(v[0], (dict, list))):
            yield from leaves(v, path)
        else:
            yield path, d, k


def typed_leaves(doc):
    for key in _TYPED_KEYS:
        if key == "config":     # the config's own reader names its fields (tests/test_config.py)
            continue
        v = doc[key]
        if isinstance(v, (dict, list)):
            yield from leaves(v, key)
        else:
            yield key, doc, key


def pattern(path: str) -> str:
    import re
    return re.sub(r"\[\d+\]", "[*]", path)


def test_fixture_round_trips_exactly(doc):
    art = DesignArtifact.from_json(doc)
    assert canonical(art.to_json()) == canonical(doc)
    assert DesignArtifact.from_json(art.to_json()).to_json() == art.to_json()
    assert art.n_modes == (3, 3) and art.control.structure == "robust" and art.control.servo is not None


def test_every_typed_field_is_read(doc):
    """Deleting any typed leaf is refused with its name, unless to_json derives it."""
    cases = list(typed_leaves(doc))
    assert len(cases) > 60
    for path, parent, key in cases:
        if isinstance(parent, list):    # an element of a numeric list: the list's length check covers it
            continue
        d = copy.deepcopy(doc)
        # walk the copy to the same parent
        node = d
        for part in _split(path)[:-1]:
            node = node[part]
        del node[key]
        kind = pattern(path)
        if kind in DERIVED:
            assert canonical(DesignArtifact.from_json(d).to_json()) == canonical(doc), path
            continue
        if kind in OPTIONAL:
            continue
        with pytest.raises(ArtifactError) as e:
            DesignArtifact.from_json(d)
        assert _names(str(e.value), path), (path, str(e.value))


def test_wrong_types_are_named(doc):
    """A string where a number or list stands, or a number where a string stands: refused, field named."""
    for path, parent, key in typed_leaves(doc):
        kind = pattern(path)
        if kind in DERIVED or kind in OPTIONAL or isinstance(parent, list) or path in ("generator.version",):
            continue
        d = copy.deepcopy(doc)
        node = d
        for part in _split(path)[:-1]:
            node = node[part]
        node[key] = 12.5 if isinstance(node[key], str) else "not a number"
        with pytest.raises(ArtifactError) as e:
            DesignArtifact.from_json(d)
        assert _names(str(e.value), path), (path, str(e.value))


def test_schema_version_and_file_errors(doc, tmp_path):
    for v in (None, DESIGN_SCHEMA_VERSION + 1, "1"):
        d = dict(doc, schema_version=v)
        with pytest.raises(ArtifactError, match=f"schema_version {v!r}, this invctl reads {DESIGN_SCHEMA_VERSION}"):
            DesignArtifact.from_json(d)
    with pytest.raises(ArtifactError, match="does not exist"):
        DesignArtifact.load(tmp_path / "missing")
    with pytest.raises(ArtifactError, match="not found"):
        DesignArtifact.load(tmp_path)
    (tmp_path / "design.json").write_text("[1, 2]")
    with pytest.raises(ArtifactError, match="top level must be an object"):
        DesignArtifact.load(tmp_path)
    (tmp_path / "design.json").write_text(json.dumps(dict(doc, schema_version=0)))
    with pytest.raises(ArtifactError, match="redesign with 'invctl design"):
        DesignArtifact.load(tmp_path)
    (tmp_path / "design.json").write_text(json.dumps(doc))
    art, digest = DesignArtifact.load(tmp_path)
    assert len(digest) == 64 and art.to_json() == doc


def test_exact_structure_and_robust_set_round_trip(doc):
    """The other shapes of the file: the paper's exact law (no servo) and a design --robust harmonic set."""
    from codegen.design.artifact import _harmonic_json
    d = copy.deepcopy(doc)
    d["control"].update(structure="exact", servo=None, encoder_counts_per_rev=None)
    art = DesignArtifact.from_json(d)
    assert art.control.servo is None and canonical(art.to_json()) == canonical(d)
    base = DesignArtifact.from_json(doc)
    flipped = [_harmonic_json(type(h)(h.k, h.f_n, tuple(-a for a in h.amplitudes), h.phase, h.basis), stats=True)
               for h in base.harmonics]
    d = dict(copy.deepcopy(doc), robust={"criterion": "minimax", "harmonics": flipped,
                                        "nominal_peak_beam_deflection_m": 2.5e-7})
    art = DesignArtifact.from_json(d)
    assert art.robust_nominal_peak_beam_deflection_m == 2.5e-7
    assert [h.amplitudes for h in art.robust_harmonics] == [tuple(-a for a in h.amplitudes) for h in base.harmonics]
    assert canonical(art.to_json()) == canonical(d)
    del d["robust"]["nominal_peak_beam_deflection_m"]
    with pytest.raises(ArtifactError, match="robust.nominal_peak_beam_deflection_m"):
        DesignArtifact.from_json(d)


def test_model_params_must_reproduce_the_vector(doc):
    d = copy.deepcopy(doc)
    d["model"]["params"]["link1"]["EI_Nm2"] *= 1.01
    with pytest.raises(ArtifactError, match="model.params does not reproduce model.param_vector"):
        DesignArtifact.from_json(d)


def _split(path: str) -> list:
    out = []
    for part in path.split("."):
        while "[" in part:
            name, rest = part.split("[", 1)
            if name:
                out.append(name)
            idx, part = rest.split("]", 1)
            out.append(int(idx))
        if part:
            out.append(part)
    return out


def _names(msg: str, path: str) -> bool:
    """The message names the field or one of the objects holding it."""
    parts = path.split(".")
    return any(".".join(parts[:i]) in msg for i in range(len(parts), 0, -1))
