"""Read the interface constants of a generated controller from its header (the one source of truth).

The sensor frame the HIL carries is derived from the header's ``ivc_sensors_t`` typedef: the
exact structure has ``int32_t q[IVC_NX]; int32_t qd[IVC_NX]; uint32_t tick;`` (with the
``IVC_SENSOR_Q_SHIFT_*`` tables), the robust one ``int32_t enc[IVC_N_JOINTS]; uint32_t tick;``
(with ``IVC_ENCODER_COUNTS_PER_REV``).  Any other layout is refused rather than guessed.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path


class HeaderError(ValueError):
    pass


@dataclass(frozen=True)
class SensorField:
    """One member of ``ivc_sensors_t``: C type, name and element count (1 for a scalar)."""

    c_type: str
    name: str
    count: int
    is_array: bool


@dataclass(frozen=True)
class CtrlInterface:
    q_shifts: tuple[int, ...]      # exact structure only (empty for robust)
    qd_shifts: tuple[int, ...]
    torque_shift: int
    rate_hz: float
    move_ticks: int
    sources: tuple[Path, ...]      # the controller's C files a node links (host test hooks excluded)
    include_dir: Path
    structure: str = "exact"       # "exact" (all states) or "robust" (joint encoder counts)
    sensor_fields: tuple[SensorField, ...] = ()
    encoder_counts_per_rev: int | None = None   # robust: the controller's counts per revolution


def _array(text: str, name: str) -> tuple[int, ...]:
    m = re.search(rf"{name}\s*\[[^\]]*\]\s*=\s*\{{([^}}]*)\}}", text)
    if not m:
        raise HeaderError(f"generated header has no {name}[] table")
    return tuple(int(v) for v in m.group(1).split(","))


def _define(text: str, name: str) -> str:
    m = re.search(rf"#define\s+{name}\s+([0-9.]+)u?\b", text)
    if not m:
        raise HeaderError(f"generated header has no #define {name}")
    return m.group(1)


def sensor_fields(text: str) -> tuple[SensorField, ...]:
    """The members of ``typedef struct { ... } ivc_sensors_t;`` in declaration order."""
    m = re.search(r"typedef\s+struct\s*\{([^}]*)\}\s*ivc_sensors_t\s*;", text)
    if not m:
        raise HeaderError("generated header has no 'typedef struct { ... } ivc_sensors_t;'")
    body = re.sub(r"/\*.*?\*/", "", m.group(1), flags=re.S)
    out = []
    for decl in (d.strip() for d in body.split(";")):
        if not decl:
            continue
        f = re.fullmatch(r"(u?int(?:8|16|32)_t)\s+(\w+)\s*(?:\[\s*(\w+)\s*\])?", decl)
        if not f:
            raise HeaderError(f"ivc_sensors_t member {decl!r} is not '<intN_t> name' or '<intN_t> name[N]'")
        size = f.group(3)
        if size is None:
            count = 1
        elif size.isdigit():
            count = int(size)
        else:
            count = int(_define(text, size))
        out.append(SensorField(f.group(1), f.group(2), count, size is not None))
    return tuple(out)


def _structure(fields: tuple[SensorField, ...]) -> str:
    kinds = {(f.name, f.c_type, f.is_array) for f in fields}
    if ("tick", "uint32_t", False) not in kinds:
        raise HeaderError("ivc_sensors_t has no 'uint32_t tick' member (the node's sequence check needs it)")
    rest = kinds - {("tick", "uint32_t", False)}
    if rest == {("q", "int32_t", True), ("qd", "int32_t", True)}:
        return "exact"
    if rest == {("enc", "int32_t", True)}:
        return "robust"
    raise HeaderError(f"ivc_sensors_t layout {[(f.c_type, f.name, f.count) for f in fields]} is neither the "
                      "exact structure's (q[], qd[], tick) nor the robust one's (enc[], tick)")


def read_interface(c_dir: str | Path) -> CtrlInterface:
    d = Path(c_dir)
    h = d / "ivc_ctrl.h"
    if not h.is_file():
        raise HeaderError(f"{h} not found: run 'invctl generate DESIGN_DIR' first")
    text = h.read_text()
    sources = tuple(sorted(p for p in d.glob("*.c") if p.name != "ivc_hooks.c"))
    fields = sensor_fields(text)
    structure = _structure(fields)
    common = dict(torque_shift=int(_define(text, "IVC_TORQUE_Q_SHIFT")), rate_hz=float(_define(text, "IVC_RATE_HZ")),
                  move_ticks=int(_define(text, "IVC_MOVE_TICKS")), sources=sources, include_dir=d,
                  structure=structure, sensor_fields=fields)
    if structure == "exact":
        return CtrlInterface(_array(text, "IVC_SENSOR_Q_SHIFT_Q"), _array(text, "IVC_SENSOR_Q_SHIFT_QD"), **common)
    return CtrlInterface((), (), encoder_counts_per_rev=int(_define(text, "IVC_ENCODER_COUNTS_PER_REV")), **common)
