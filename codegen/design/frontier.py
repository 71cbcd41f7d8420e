"""The move-time frontier: residual ratio against arrival time for every method.

For each move time ``T = n / f_N`` (``n`` from ``[frontier] periods``) one job designs the
nominal and the robust invariant harmonics, evaluates computed torque, ZV, ZVD and EI
shaping and both invariant designs on the nominal plant and on the stiffness band, and
returns plain numbers. Jobs are independent (a config in, a dict out, no global state),
so they run as independent tasks (serially or on Dask, :mod:`codegen.common.tasks`).

Harmonics must fit the move: at ``T = n / f_N`` the harmonic ``k f_N`` has ``k n``
periods, which must be integral; each job keeps the candidates ``k`` that fit.
"""
from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Callable

from codegen.common.tasks import check_workers, run_tasks
from codegen.design.config import ConfigError, DesignConfig

METHODS = ("computed_torque", "zv", "zvd", "ei", "invariant", "robust")
Progress = Callable[[str], None]


def fitting_ks(candidates: tuple[float, ...], periods: int) -> tuple[float, ...]:
    """The harmonics whose periods fit a move of ``periods`` first-mode periods exactly."""
    return tuple(k for k in candidates if abs(k * periods - round(k * periods)) < 1e-9 and round(k * periods) >= 1)


def point_config(cfg: DesignConfig, periods: int) -> DesignConfig:
    """The design configuration of one frontier point (move time ``periods / f_N``)."""
    fc = cfg.frontier
    ks = fitting_ks(fc.k_candidates, periods)
    if not ks:
        raise ConfigError(f"frontier.k_candidates: no harmonic fits a move of {periods} periods "
                          f"(k * {periods} must be integral)")
    rc = replace(cfg.robust, enabled=False, stiffness_scales=fc.robust_stiffness_scales, payload_scales=(1.0,),
                 exchange_rounds=fc.robust_exchange_rounds, extra_k=())
    move = replace(cfg.move, periods=periods, dt_s=fc.dt_s)
    return replace(cfg, move=move, harmonics=replace(cfg.harmonics, k=ks), robust=rc)


def frontier_point(cfg: DesignConfig, periods: int) -> dict:
    """One move time: every method on the nominal plant and the stiffness band (picklable)."""
    from codegen.design.problem import (computed_torque_reference, metrics, optimize_harmonics, prepare, residual_ratio,
                                        run_methods, shaped_reference)
    from codegen.design.robust import robust_design
    t0 = time.perf_counter()
    pc = point_config(cfg, periods)
    problem, _ = prepare(pc)
    inv, opt = optimize_harmonics(problem)
    refs = {"computed_torque": computed_torque_reference(problem, inv)}
    for s in ("zv", "zvd", "ei"):
        refs[s] = shaped_reference(problem, s)
    refs["invariant"] = inv
    rob = robust_design(problem, pc.robust, nominal=opt)
    refs["robust"] = rob.reference
    band = sorted(set(cfg.frontier.band_stiffness_scales) | {1.0})
    plants = [problem.plant(k) for k in band]
    runs = run_methods(problem, refs, plants, pc.move.hold_s)
    rows = []
    for r in runs:
        m = metrics(problem, r, pc.move.hold_s)
        rows.append({"method": r.name, "stiffness_scale": r.plant.stiffness_scale,
                     "residual_m": m["peak_beam_deflection_m"], "peak_dynamic_m": m["peak_dynamic_deflection_m"],
                     "ratio": residual_ratio(m)})
    methods = {}
    for name, ref in refs.items():
        mine = [r for r in rows if r["method"] == name]
        nominal = next(r for r in mine if r["stiffness_scale"] == 1.0)
        methods[name] = {
            "arrival_s": ref.duration,
            "shaper_s": ref.shaper.duration if ref.shaper else 0.0,
            "harmonics_k": [h.k for h in ref.harmonics],
            "ratio_nominal": nominal["ratio"],
            "ratio_worst_band": max(r["ratio"] for r in mine),
            "plants": {f"{r['stiffness_scale']:g}": r["ratio"] for r in mine},
        }
    return {"periods": periods, "move_time_s": problem.duration, "f_n_hz": problem.f_n,
            "harmonics_k": list(pc.harmonics.k), "base_degree": problem.config.harmonics.base_degree,
            "robust_models": [list(k) for k in rob.models],
            "robust_predicted_torque_change": rob.predicted_torque_change,
            "methods": methods, "wall_s": time.perf_counter() - t0}


def shortest_below(points: list[tuple[float, float]], bound: float) -> float | None:
    """Earliest arrival time from which every later sampled point stays at or below ``bound``.

    ``points`` are (arrival time, ratio). A lucky dip below the bound followed by a point
    above it does not count: an engineer needs the bound to hold for any longer move too.
    ``None`` if even the longest move misses the bound.
    """
    best = None
    for t, v in sorted(points, reverse=True):
        if v > bound:
            break
        best = t
    return best


def summarize(points: list[dict], bounds: tuple[float, ...]) -> dict:
    """Per method: the shortest arrival time below each bound, nominal and over the band."""
    out = {}
    for m in METHODS:
        pts = [(p["methods"][m]["arrival_s"], p["methods"][m]) for p in points if m in p["methods"]]
        if not pts:
            continue
        out[m] = {}
        for b in bounds:
            out[m][f"{b:g}"] = {
                "nominal_s": shortest_below([(t, v["ratio_nominal"]) for t, v in pts], b),
                "band_s": shortest_below([(t, v["ratio_worst_band"]) for t, v in pts], b),
            }
    return out


def run_frontier(cfg: DesignConfig, workers: int = 1, progress: Progress | None = None,
                 scheduler: str | None = None) -> dict:
    """All frontier points and their summary; the points are tasks of
    :func:`codegen.common.tasks.run_tasks` (serial, a local Dask cluster of ``workers``, or ``scheduler``)."""
    fc = cfg.frontier
    check_workers(workers, scheduler)
    for n in fc.periods:
        point_config(cfg, n)            # fail fast on a move no harmonic fits
    t0 = time.perf_counter()
    points = run_tasks(frontier_point, [(cfg, n) for n in fc.periods], workers=workers, scheduler=scheduler,
                       label="frontier", names=[f"T = {n}/f_N" for n in fc.periods], say=progress,
                       cost=[n * n for n in fc.periods])     # sensitivities ~ amplitudes x move length
    return {
        "preset": cfg.name,
        "f_n_hz": points[0]["f_n_hz"],
        "periods": list(fc.periods),
        "band_stiffness_scales": sorted(set(fc.band_stiffness_scales) | {1.0}),
        "bounds": list(fc.bounds),
        "hold_s": cfg.move.hold_s,
        "dt_s": fc.dt_s,
        "k_candidates": list(fc.k_candidates),
        "points": points,
        "shortest_arrival_s": summarize(points, fc.bounds),
        "workers": workers,
        "scheduler": scheduler,
        "wall_s": time.perf_counter() - t0,
    }


def ratio_db(x: float) -> float:
    return 20 * math.log10(max(x, 1e-300))
