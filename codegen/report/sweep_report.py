"""``invctl sweep``: one grid point as a task, and sweep.json / sweep.md / sweep.png.

:func:`design_point` is what a worker runs: it designs one point and returns the design
folder's files as bytes with the point's figures, so a worker on another machine (a Dask
cluster) needs no shared filesystem; :func:`write_sweep` writes everything on the client.
"""
from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from codegen.design.config import config_from_dict  # noqa: E402
from codegen.design.sweep import SWEEP_METHODS, Grid, fmt_value, point_label, point_metrics  # noqa: E402
from codegen.report.design_report import METHOD_LABEL, write_design  # noqa: E402

SCHEMA_VERSION = 1


def design_point(config: dict, name: str) -> dict:
    """Design one grid point; returns ``{"metrics", "files", "wall_s"}`` (picklable).

    A point the design refuses (an infeasible servo, an unstable zero dynamics, a diverging
    loop: what ``invctl design`` exits 2 on) returns ``{"error", "wall_s"}`` instead, so one bad
    corner does not discard the rest of a grid; anything else is a bug and propagates.
    """
    from codegen.control.sim import SimulationError
    from codegen.design.pipeline import design
    from codegen.design.problem import DesignError
    from codegen.model.zero_dynamics import UnstableZeroDynamics
    t = time.perf_counter()
    try:
        res = design(config_from_dict(config, name=name))
    except (DesignError, SimulationError, UnstableZeroDynamics) as e:
        return {"error": f"{type(e).__name__}: {e}", "wall_s": time.perf_counter() - t}
    with tempfile.TemporaryDirectory(prefix="invctl-sweep-") as tmp:
        write_design(res, Path(tmp))
        files = {p.name: p.read_bytes() for p in sorted(Path(tmp).iterdir()) if p.is_file()}
    return {"metrics": point_metrics(res.summary), "files": files, "wall_s": time.perf_counter() - t}


def sweep_json(grid: Grid, results: list[dict], execution: dict) -> dict:
    points = []
    for pt, r in zip(grid.points, results):
        failed = "error" in r
        points.append({"index": pt.index, "folder": None if failed else f"points/{pt.folder}", "values": pt.values,
                       **({"error": r["error"]} if failed else r["metrics"]), "wall_s": r["wall_s"]})
    return {"schema_version": SCHEMA_VERSION, "grid_file": grid.source, "base": grid.base,
            "grid": {k: list(v) for k, v in zip(grid.keys, grid.values)}, "points": points, "execution": execution}


def _fig(data: dict, path: Path) -> None:
    pts = [p for p in data["points"] if "error" not in p]
    x = list(range(len(pts)))
    labels = [point_label(p["values"]) for p in pts]
    fig, ax = plt.subplots(3, 1, figsize=(max(8.0, 0.6 * len(pts) + 4), 10), sharex=True)
    ax[0].plot(x, [p["attenuation_db"] for p in pts], "o-")
    ax[0].set(ylabel="attenuation [dB]", title="Invariant harmonics against computed torque (same loop)")
    ax[1].plot(x, [100 * p["torque_change_ratio"] for p in pts], "o-", color="C1")
    ax[1].set(ylabel="torque change [%]")
    for j, m in enumerate(SWEEP_METHODS):
        ys = [p["methods"][m]["ratio"] if m in p["methods"] else float("nan") for p in pts]
        if any(y == y for y in ys):
            ax[2].semilogy(x, ys, "o-", color=f"C{j}", label=METHOD_LABEL.get(m, m))
    ax[2].set(ylabel="peak residual / peak dynamic deflection")
    ax[2].legend(fontsize=8)
    ax[2].set_xticks(x)
    ax[2].set_xticklabels(labels, rotation=60, ha="right", fontsize=8)
    for a in ax:
        a.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _markdown(data: dict) -> str:
    keys = list(data["grid"])
    methods = [m for m in SWEEP_METHODS if any(m in p.get("methods", {}) for p in data["points"])]
    base = data["base"].get("preset") or data["base"].get("config")
    ex = data["execution"]
    lines = [f"# Sweep of {Path(data['grid_file']).name}", "",
             f"Base: {base}. {len(data['points'])} points ({' x '.join(str(len(v)) for v in data['grid'].values())}), "
             f"run on {ex['backend']} in {ex['wall_s']:.1f} s. Each point's design folder is `points/NNN/`.", "",
             "Attenuation: invariant harmonics' peak residual against computed torque's on the nominal plant, in the "
             "loop that runs (the design's structure). Residual ratio: peak residual tip deflection over the hold "
             "divided by the move's own peak dynamic deflection.", "",
             "| point | " + " | ".join(f"`{k}`" for k in keys) + " | f_N [Hz] | move [s] | attenuation [dB] | "
             "torque change [%] | " + " | ".join(f"{METHOD_LABEL.get(m, m)} ratio" for m in methods) + " |",
             "|" + "---|" * (len(keys) + 5 + len(methods))]
    for p in data["points"]:
        vals = " | ".join(fmt_value(p["values"][k]) for k in keys)
        if "error" in p:
            lines.append(f"| {p['index']:03d} | {vals} | refused: {p['error'].replace('|', '/')} |")
            continue
        ratios = " | ".join(f"{p['methods'][m]['ratio']:.3g}" if m in p["methods"] else "-" for m in methods)
        lines.append(f"| [{p['index']:03d}]({p['folder']}/report.md) | {vals} | {p['f_n_hz']:.4f} | {p['duration_s']:.3f} | "
                     f"{p['attenuation_db']:.1f} | {100 * p['torque_change_ratio']:.2f} | {ratios} |")
    lines += ["", "![sweep](sweep.png)" if any("error" not in p for p in data["points"]) else "", ""]
    return "\n".join(lines)


def write_point(grid: Grid, index: int, result: dict, out: Path) -> dict:
    """Write one finished point's design folder into ``out/points/NNN``; returns the result without
    its files (what the sweep keeps in memory)."""
    if "error" not in result:
        d = out / "points" / grid.points[index].folder
        d.mkdir(parents=True)
        for name, blob in result["files"].items():
            (d / name).write_bytes(blob)
    return {k: v for k, v in result.items() if k != "files"}


def write_sweep(grid: Grid, results: list[dict], execution: dict, out: Path) -> dict:
    """Write sweep.json, sweep.md and sweep.png into ``out`` (the points' folders are written by
    :func:`write_point` as they finish)."""
    data = sweep_json(grid, results, execution)
    (out / "sweep.json").write_text(json.dumps(data, indent=1, allow_nan=False) + "\n")
    if any("error" not in p for p in data["points"]):
        _fig(data, out / "sweep.png")
    (out / "sweep.md").write_text(_markdown(data))
    return data
