"""Read the interface constants of a generated controller from its header (the one source of truth)."""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path


class HeaderError(ValueError):
    pass


@dataclass(frozen=True)
class CtrlInterface:
    q_shifts: tuple[int, ...]
    qd_shifts: tuple[int, ...]
    torque_shift: int
    rate_hz: float
    move_ticks: int
    sources: tuple[Path, ...]      # the controller's C files a node links (host test hooks excluded)
    include_dir: Path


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


def read_interface(c_dir: str | Path) -> CtrlInterface:
    d = Path(c_dir)
    h = d / "ivc_ctrl.h"
    if not h.is_file():
        raise HeaderError(f"{h} not found: run 'invctl generate DESIGN_DIR' first")
    text = h.read_text()
    sources = tuple(sorted(p for p in d.glob("*.c") if p.name != "ivc_hooks.c"))
    return CtrlInterface(_array(text, "IVC_SENSOR_Q_SHIFT_Q"), _array(text, "IVC_SENSOR_Q_SHIFT_QD"),
                         int(_define(text, "IVC_TORQUE_Q_SHIFT")), float(_define(text, "IVC_RATE_HZ")),
                         int(_define(text, "IVC_MOVE_TICKS")), sources, d)
