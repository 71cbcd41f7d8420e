"""``c/controller.json``: what a generated controller is, for everything that drives it (HIL, fuzzer, benchmarks).

``invctl generate`` writes it from the same numbers that fill ``ivc_ctrl.h`` (``emit.render_all``), so
nothing downstream parses C. Reading checks every field by name and type and refuses another schema
version or a sensor layout that is neither structure's, naming what is wrong.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from codegen.model.names import coord_names
from codegen.model.params import ENCODER_MAX_COUNTS_PER_REV

MANIFEST_FILE = "controller.json"
SCHEMA_VERSION = 1
STRUCTURES = ("exact", "robust")
NUMERICS = ("q31", "float32")
C_TYPES = ("int8_t", "uint8_t", "int16_t", "uint16_t", "int32_t", "uint32_t")


class ManifestError(ValueError):
    pass


@dataclass(frozen=True)
class SensorField:
    """One member of ``ivc_sensors_t``: C type, name, element count and the macro sizing an array."""

    c_type: str
    name: str
    count: int
    is_array: bool
    size_macro: str | None = None

    def declaration(self) -> str:
        return f"{self.c_type} {self.name}[{self.size_macro}]" if self.is_array else f"{self.c_type} {self.name}"


def sensor_layout(structure: str, nx: int, n_joints: int = 2) -> tuple[SensorField, ...]:
    """The sensor struct of a structure: exact reads all states, robust the joint encoders."""
    tick = SensorField("uint32_t", "tick", 1, False)
    if structure == "exact":
        return (SensorField("int32_t", "q", nx, True, "IVC_NX"), SensorField("int32_t", "qd", nx, True, "IVC_NX"), tick)
    if structure == "robust":
        return (SensorField("int32_t", "enc", n_joints, True, "IVC_N_JOINTS"), tick)
    raise ManifestError(f"structure {structure!r}: one of {', '.join(STRUCTURES)}")


def coordinate_names(n_modes: tuple[int, int]) -> tuple[str, ...]:
    """phi1, phi2, then the modal coordinates d<link><mode> of each link (the model's own names)."""
    return coord_names(*n_modes)


@dataclass(frozen=True)
class ControllerManifest:
    structure: str
    numeric: str
    target: str
    rate_hz: float
    move_ticks: int
    max_gap_ticks: int
    n_modes: tuple[int, int]
    torque_shift: int                     # torque [N m] = raw * 2^-torque_shift
    sensor_fields: tuple[SensorField, ...]
    sources: tuple[str, ...]              # the controller's C files a node links (host test hooks excluded)
    design_sha256: str
    generator: str
    q_shifts: tuple[int, ...] = ()        # exact: value = raw * 2^-shift per coordinate
    qd_shifts: tuple[int, ...] = ()
    encoder_counts_per_rev: int | None = None   # robust
    schema_version: int = SCHEMA_VERSION
    c_dir: Path | None = field(default=None, compare=False)   # where it was read from (not serialized)

    @property
    def nx(self) -> int:
        return 2 + self.n_modes[0] + self.n_modes[1]

    @property
    def coordinate_names(self) -> tuple[str, ...]:
        return coordinate_names(self.n_modes)

    @property
    def include_dir(self) -> Path:
        if self.c_dir is None:
            raise ManifestError("manifest not read from a folder: no include directory")
        return self.c_dir

    @property
    def source_paths(self) -> tuple[Path, ...]:
        return tuple(self.include_dir / s for s in self.sources)

    def to_json(self) -> dict[str, Any]:
        return {
            "schema_version": self.schema_version, "structure": self.structure, "numeric": self.numeric,
            "target": self.target, "rate_hz": self.rate_hz, "move_ticks": self.move_ticks,
            "max_gap_ticks": self.max_gap_ticks, "n_modes": list(self.n_modes), "nx": self.nx,
            "torque_shift": self.torque_shift,
            "sensor_fields": [{"c_type": f.c_type, "name": f.name, "count": f.count, "is_array": f.is_array,
                               "size_macro": f.size_macro} for f in self.sensor_fields],
            "q_shifts": list(self.q_shifts), "qd_shifts": list(self.qd_shifts),
            "encoder_counts_per_rev": self.encoder_counts_per_rev,
            "sources": list(self.sources), "design_sha256": self.design_sha256, "generator": self.generator,
        }

    def dumps(self) -> str:
        return json.dumps(self.to_json(), indent=1, sort_keys=True) + "\n"

    @classmethod
    def from_json(cls, d: Any, where: str = MANIFEST_FILE, c_dir: Path | None = None) -> "ControllerManifest":
        if not isinstance(d, dict):
            raise ManifestError(f"{where}: not a JSON object")

        def get(key: str, typ, check=None, what: str = ""):
            if key not in d:
                raise ManifestError(f"{where}: missing field {key!r}")
            v = d[key]
            ok = isinstance(v, typ) and not (typ is not bool and isinstance(v, bool))
            if not ok or (check is not None and not check(v)):
                raise ManifestError(f"{where}: field {key!r} = {v!r} is not {what or typ.__name__}")
            return v

        ver = get("schema_version", int)
        if ver != SCHEMA_VERSION:
            raise ManifestError(f"{where}: schema_version {ver}, this invctl reads {SCHEMA_VERSION}: regenerate the controller")
        structure = get("structure", str, lambda v: v in STRUCTURES, f"one of {STRUCTURES}")
        n_modes = get("n_modes", list, lambda v: len(v) == 2 and all(isinstance(x, int) and not isinstance(x, bool)
                                                                    and 1 <= x <= 8 for x in v), "two mode counts in 1..8")
        nx = 2 + n_modes[0] + n_modes[1]
        get("nx", int, lambda v: v == nx, f"2 + the mode counts ({nx})")
        ints = lambda v: all(isinstance(x, int) and not isinstance(x, bool) for x in v)  # noqa: E731
        raw_fields = get("sensor_fields", list, lambda v: all(isinstance(x, dict) for x in v), "a list of objects")
        fields = []
        for i, f in enumerate(raw_fields):
            try:
                sf = SensorField(f["c_type"], f["name"], f["count"], f["is_array"], f.get("size_macro"))
            except KeyError as e:
                raise ManifestError(f"{where}: sensor_fields[{i}] has no {e.args[0]!r}") from None
            if sf.c_type not in C_TYPES or not isinstance(sf.count, int) or sf.count < 1:
                raise ManifestError(f"{where}: sensor_fields[{i}] {f!r}: not an intN_t member with a count >= 1")
            fields.append(sf)
        fields = tuple(fields)
        expect = sensor_layout(structure, nx)
        if fields != expect:
            raise ManifestError(f"{where}: sensor layout {[f.declaration() for f in fields]} is not the {structure} "
                                f"structure's {[f.declaration() for f in expect]}")
        q_shifts = tuple(get("q_shifts", list, ints, "a list of integers"))
        qd_shifts = tuple(get("qd_shifts", list, ints, "a list of integers"))
        enc = d.get("encoder_counts_per_rev")
        if structure == "exact":
            if len(q_shifts) != nx or len(qd_shifts) != nx:
                raise ManifestError(f"{where}: q_shifts/qd_shifts need {nx} entries each (one per coordinate)")
        elif not (isinstance(enc, int) and not isinstance(enc, bool) and 2 <= enc <= ENCODER_MAX_COUNTS_PER_REV):
            raise ManifestError(f"{where}: field 'encoder_counts_per_rev' = {enc!r} is not an integer in 2..2^32")
        sources = tuple(get("sources", list, lambda v: v and all(isinstance(x, str) and x.endswith(".c")
                                                                 and "/" not in x for x in v), "a list of .c file names"))
        m = cls(structure=structure,
                numeric=get("numeric", str, lambda v: v in NUMERICS, f"one of {NUMERICS}"),
                target=get("target", str),
                rate_hz=float(get("rate_hz", (int, float), lambda v: v > 0, "a positive number")),
                move_ticks=get("move_ticks", int, lambda v: v > 0, "a positive integer"),
                max_gap_ticks=get("max_gap_ticks", int, lambda v: v >= 1, "an integer >= 1"),
                n_modes=(n_modes[0], n_modes[1]), torque_shift=get("torque_shift", int),
                sensor_fields=fields, sources=sources, design_sha256=get("design_sha256", str),
                generator=get("generator", str), q_shifts=q_shifts, qd_shifts=qd_shifts,
                encoder_counts_per_rev=enc if structure == "robust" else None, c_dir=c_dir)
        if c_dir is not None:
            missing = [s for s in sources if not (c_dir / s).is_file()]
            if missing:
                raise ManifestError(f"{where}: sources {missing} are not in {c_dir}")
        return m


def load_manifest(c_dir: str | Path) -> ControllerManifest:
    """The manifest of a generated controller folder (``invctl generate``'s ``c/``)."""
    d = Path(c_dir)
    p = d / MANIFEST_FILE
    if not p.is_file():
        raise ManifestError(f"{p} not found: run 'invctl generate DESIGN_DIR' first")
    try:
        data = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise ManifestError(f"{p}: not valid JSON: {e}") from None
    return ControllerManifest.from_json(data, str(p), c_dir=d)
