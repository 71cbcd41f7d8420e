"""``invctl sweep``: a grid over config values, one design per point.

A grid file is TOML with two tables::

    [base]
    preset = "neusser2022"          # or: config = "arm.toml" (relative to the grid file)

    [grid]
    "model.payload_mass_kg" = [0.5, 1.0, 2.0]
    "path.span_rad" = [1.0, 1.5708]
    "move.periods" = [10, 16]

Every quoted dotted key names a field of the design config (``[model.link1] EI_Nm2`` is
``"model.link1.EI_Nm2"``) and maps to a non-empty list of values; the points are the product of
the lists, in the file's key order (the last key varies fastest).  :func:`load_grid` validates
the whole grid, every point's config included, before any design runs, and names what is wrong.
"""
from __future__ import annotations

import copy
import itertools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from codegen.design.config import ConfigError, DesignConfig, config_from_dict, load_config, load_preset, read_toml

#: refuse grids larger than this (a typo such as a 1000-element list should not start a week of work)
MAX_POINTS = 1000
#: methods whose residual ratio a sweep reports, when the design has them
SWEEP_METHODS = ("computed_torque", "invariant", "zv", "zvd", "ei", "robust")


class GridError(ConfigError):
    """A grid file that cannot be swept; the message names the file and the key."""


@dataclass(frozen=True)
class GridPoint:
    index: int
    values: dict[str, Any]       # grid key -> value of this point
    config: dict                 # the whole design config of the point (config_from_dict's input)

    @property
    def folder(self) -> str:
        return f"{self.index:03d}"

    @property
    def label(self) -> str:
        return point_label(self.values)


@dataclass(frozen=True)
class Grid:
    source: str                  # the grid file
    base: dict                   # {"preset": NAME} or {"config": PATH}
    keys: tuple[str, ...]
    values: tuple[tuple, ...]    # per key, its list
    points: tuple[GridPoint, ...]


def fmt_value(v: Any) -> str:
    """A grid value as the sweep's tables and labels print it."""
    return f"{v:g}" if isinstance(v, float) else str(v)


def point_label(values: dict[str, Any]) -> str:
    """``field=value, ...`` of a point's grid values, by the last part of each key."""
    return ", ".join(f"{k.rsplit('.', 1)[-1]}={fmt_value(v)}" for k, v in values.items())


def _base_config(base: Any, where: Path) -> tuple[dict, DesignConfig]:
    src = where.name
    if not isinstance(base, dict):
        raise GridError(f"{src}: [base] is missing: give preset = \"NAME\" or config = \"FILE.toml\"")
    unknown = sorted(set(base) - {"preset", "config"})
    if unknown:
        raise GridError(f"{src}: [base] has unknown key(s) {', '.join(unknown)}; allowed: preset, config")
    if ("preset" in base) == ("config" in base):
        raise GridError(f"{src}: [base] needs exactly one of preset = \"NAME\" or config = \"FILE.toml\"")
    key = "preset" if "preset" in base else "config"
    if not isinstance(base[key], str):
        raise GridError(f"{src}: [base] {key} must be a string (got {base[key]!r})")
    try:
        if key == "preset":
            cfg = load_preset(base["preset"])
            info = {"preset": base["preset"]}
        else:
            path = (where.parent / base["config"]).resolve()
            cfg = load_config(path)
            info = {"config": str(path)}
    except ConfigError as e:
        raise GridError(f"{src}: [base] {key}: {e}") from None
    return info, cfg


def _leaf(data: dict, key: str, src: str) -> None:
    """Check that the dotted ``key`` names a value (not a table) of the config dict ``data``."""
    node: Any = data
    parts = key.split(".")
    for i, part in enumerate(parts):
        if not isinstance(node, dict) or part not in node:
            where = ".".join(parts[:i]) or "the config"
            fields = ", ".join(sorted(node)) if isinstance(node, dict) else "none (it is a value)"
            raise GridError(f"{src}: grid key {key!r}: {where} has no field {part!r}; its fields: {fields}")
        node = node[part]
    if isinstance(node, dict):
        raise GridError(f"{src}: grid key {key!r} names a table; sweep one of its fields: "
                        f"{', '.join(f'{key}.{k}' for k in sorted(node))}")


def _set(data: dict, key: str, value: Any) -> None:
    *head, last = key.split(".")
    node = data
    for part in head:
        node = node[part]
    node[last] = value


def load_grid(path: str | Path) -> Grid:
    """Read and validate a grid file (see the module docstring); raises :class:`GridError`."""
    p = Path(path)
    data = read_toml(p, "grid file", GridError)
    unknown = sorted(set(data) - {"base", "grid"})
    if unknown:
        raise GridError(f"{p.name}: unknown table(s) {', '.join(unknown)}; a grid file has [base] and [grid]")
    base_info, base_cfg = _base_config(data.get("base"), p)
    grid = data.get("grid")
    if not isinstance(grid, dict) or not grid:
        raise GridError(f"{p.name}: [grid] is missing or empty: give at least one \"section.field\" = [values]")
    base_dict = base_cfg.to_dict()
    base_dict.pop("name", None)
    keys = tuple(grid)
    for k in keys:
        v = grid[k]
        if isinstance(v, dict):
            raise GridError(f"{p.name}: grid key {k!r} is a table: quote the dotted key, e.g. \"{k}.field\" = [...]")
        if k == "name":
            raise GridError(f"{p.name}: grid key 'name' is not a config value to sweep")
        _leaf(base_dict, k, p.name)
        if not isinstance(v, list) or not v:
            raise GridError(f"{p.name}: grid key {k!r} must map to a non-empty list of values (got {v!r})")
        seen = [x for i, x in enumerate(v) if x in v[:i]]
        if seen:
            raise GridError(f"{p.name}: grid key {k!r} lists {seen[0]!r} twice")
    n = math.prod(len(grid[k]) for k in keys)
    if n > MAX_POINTS:
        raise GridError(f"{p.name}: the grid has {n} points, more than {MAX_POINTS}")
    points = []
    for i, combo in enumerate(itertools.product(*(grid[k] for k in keys))):
        d = copy.deepcopy(base_dict)
        values = dict(zip(keys, combo))
        for k, v in values.items():
            _set(d, k, v)
        label = ", ".join(f"{k} = {v!r}" for k, v in values.items())
        try:
            cfg = config_from_dict(d, name=f"{p.stem}-{i:03d}")
        except ConfigError as e:
            raise GridError(f"{p.name}: grid point {i} ({label}): {e}") from None
        unfit = _unfit_harmonics(cfg)
        if unfit:
            raise GridError(f"{p.name}: grid point {i} ({label}): harmonic(s) k = {', '.join(f'{k:g}' for k in unfit)} "
                            f"do not fit a move of {cfg.move.periods} first-mode periods (k * move.periods must be a "
                            f"positive integer; harmonics.k{' and robust.extra_k' if cfg.robust.enabled else ''})")
        # the validated config (numbers normalized), so every backend designs the same input
        points.append(GridPoint(i, values, cfg.to_dict()))
    return Grid(str(p), base_info, keys, tuple(tuple(grid[k]) for k in keys), tuple(points))


def _unfit_harmonics(cfg: DesignConfig) -> list[float]:
    """The harmonics of ``cfg`` whose periods do not fit its move: the design refuses them, and since
    the move lasts ``move.periods`` first-mode periods the test needs no f_N (frontier.fitting_ks)."""
    from codegen.design.frontier import fitting_ks
    ks = tuple(cfg.harmonics.k) + (tuple(cfg.robust.extra_k) if cfg.robust.enabled else ())
    fit = set(fitting_ks(ks, cfg.move.periods))
    return [k for k in ks if k not in fit]


def point_metrics(design_json: dict) -> dict:
    """The sweep's figures of one design (design.json): attenuation, torque change and, per
    method, the residual (peak beam deflection over the hold) and its ratio to the move's own
    peak dynamic deflection (the frontier's residual ratio)."""
    from codegen.design.problem import residual_ratio   # 0.9 s of imports that load_grid does not need
    methods = {}
    for m in SWEEP_METHODS:
        r = design_json.get("residual", {}).get(m)
        if r is None:
            continue
        methods[m] = {"residual_m": r["peak_beam_deflection_m"], "ratio": residual_ratio(r)}
    return {
        "f_n_hz": design_json["natural_frequency_hz"]["psd"],
        "duration_s": design_json["move"]["duration_s"],
        "structure": design_json["control"]["structure"],
        "attenuation_db": design_json["attenuation_db"],
        "torque_change_ratio": design_json["torque_change_ratio"],
        "methods": methods,
    }
