"""c/controller.json (codegen.ctrlgen.manifest): round trip, and every malformed field refused by name.

No design needed: the manifests are built here for both structures and several mode counts.
"""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from codegen.ctrlgen.manifest import (MANIFEST_FILE, SCHEMA_VERSION, ControllerManifest, ManifestError,
                                      coordinate_names, load_manifest, sensor_layout)
from hil import protocol

MODES = [(3, 3), (2, 2), (1, 3), (4, 2)]


def _manifest(structure: str, n_modes: tuple[int, int]) -> ControllerManifest:
    nx = 2 + sum(n_modes)
    exact = structure == "exact"
    return ControllerManifest(
        structure=structure, numeric="q31", target="host", rate_hz=1000.0, move_ticks=14000, max_gap_ticks=2,
        n_modes=n_modes, torque_shift=22, sensor_fields=sensor_layout(structure, nx),
        sources=("ivc_ctrl.c", "ivc_law.c"), design_sha256="0" * 64, generator="invctl test",
        q_shifts=tuple(range(20, 20 + nx)) if exact else (), qd_shifts=tuple(range(10, 10 + nx)) if exact else (),
        encoder_counts_per_rev=None if exact else 4096)


def _folder(tmp_path: Path, data: dict) -> Path:
    for s in ("ivc_ctrl.c", "ivc_law.c"):
        (tmp_path / s).write_text("/* */\n")
    (tmp_path / MANIFEST_FILE).write_text(json.dumps(data))
    return tmp_path


@pytest.mark.parametrize("structure", ["exact", "robust"])
@pytest.mark.parametrize("n_modes", MODES)
def test_round_trip(tmp_path, structure, n_modes):
    m = _manifest(structure, n_modes)
    back = load_manifest(_folder(tmp_path, json.loads(m.dumps())))
    assert back == m
    assert back.nx == 2 + sum(n_modes) and len(back.coordinate_names) == back.nx
    assert back.source_paths == (tmp_path / "ivc_ctrl.c", tmp_path / "ivc_law.c")


@pytest.mark.parametrize("n_modes", MODES)
def test_exact_frame_follows_the_mode_counts(n_modes):
    """The exact structure's sensor group carries 2 + n1 + n2 coordinates, named per link and mode."""
    m = _manifest("exact", n_modes)
    proto = protocol.build_protocol(fd=True, q_shifts=m.q_shifts, qd_shifts=m.qd_shifts, n_modes=m.n_modes)
    names = [s.signal.name for p in proto.group("sensor").parts for s in p.signals]
    assert names.count("tick") == 1 and len(names) == 1 + 2 * m.nx
    assert [n for n in names if n.startswith("q_")] == [f"q_{c}" for c in coordinate_names(n_modes)]
    assert coordinate_names(n_modes)[2 + n_modes[0]] == "d21"
    vals = protocol.sensor_values([0.1] * m.nx, [0.0] * m.nx, 5, proto.coord_names)
    assert set(vals) == set(names)
    with pytest.raises(ValueError, match="coordinates"):
        protocol.sensor_values([0.1] * (m.nx + 1), [0.0] * (m.nx + 1), 5, proto.coord_names)
    with pytest.raises(ValueError, match="q and qd shifts"):
        protocol.build_protocol(fd=True, q_shifts=m.q_shifts[:-1], qd_shifts=m.qd_shifts[:-1], n_modes=n_modes)


BAD = [
    (lambda d: d.pop("rate_hz"), "missing field 'rate_hz'"),
    (lambda d: d.update(schema_version=SCHEMA_VERSION + 1), "schema_version"),
    (lambda d: d.update(structure="pid"), "'structure'"),
    (lambda d: d.update(n_modes=[3]), "'n_modes'"),
    (lambda d: d.update(n_modes=[3, 0]), "'n_modes'"),
    (lambda d: d.update(nx=7), "'nx'"),
    (lambda d: d.update(rate_hz=-1), "'rate_hz'"),
    (lambda d: d.update(move_ticks=True), "'move_ticks'"),
    (lambda d: d.update(numeric="double"), "'numeric'"),
    (lambda d: d.update(sources=["../x.c"]), "'sources'"),
    (lambda d: d.update(sources=["ivc_missing.c"]), "are not in"),
    (lambda d: d["sensor_fields"].pop(0), "sensor layout"),
    (lambda d: d["sensor_fields"][0].pop("count"), "sensor_fields\\[0\\] has no 'count'"),
    (lambda d: d["sensor_fields"][0].update(c_type="float"), "sensor_fields\\[0\\]"),
]


@pytest.mark.parametrize("structure", ["exact", "robust"])
@pytest.mark.parametrize("i", range(len(BAD)))
def test_malformed_manifest_is_refused_by_name(tmp_path, structure, i):
    mutate, match = BAD[i]
    d = json.loads(_manifest(structure, (2, 2)).dumps())
    mutate(d)
    with pytest.raises(ManifestError, match=match):
        load_manifest(_folder(tmp_path, d))


def test_structure_specific_fields(tmp_path):
    d = json.loads(_manifest("exact", (2, 2)).dumps())
    d["q_shifts"] = d["q_shifts"][:-1]
    with pytest.raises(ManifestError, match="q_shifts/qd_shifts need 6"):
        load_manifest(_folder(tmp_path, d))
    d = json.loads(_manifest("robust", (2, 2)).dumps())
    d["encoder_counts_per_rev"] = 1
    with pytest.raises(ManifestError, match="'encoder_counts_per_rev'"):
        load_manifest(_folder(tmp_path, d))


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(ManifestError, match="run 'invctl generate"):
        load_manifest(tmp_path)
    (tmp_path / MANIFEST_FILE).write_text("{not json")
    with pytest.raises(ManifestError, match="not valid JSON"):
        load_manifest(tmp_path)
    (tmp_path / MANIFEST_FILE).write_text("[]")
    with pytest.raises(ManifestError, match="not a JSON object"):
        load_manifest(tmp_path)
