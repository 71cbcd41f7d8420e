"""Frontier bookkeeping: harmonics that fit, shortest-time-below-bound logic, JSON keys, CLI errors."""
import json
import math
import subprocess
import sys
from dataclasses import replace

import pytest

from codegen.design.config import ConfigError, config_from_dict
from codegen.design.frontier import METHODS, fitting_ks, point_config, shortest_below, summarize


def test_fitting_ks_keeps_integral_period_counts():
    cand = (0.5, 1.0, 1.5, 2.0, 2.5)
    assert fitting_ks(cand, 2) == cand
    assert fitting_ks(cand, 3) == (1.0, 2.0)
    assert fitting_ks((0.5,), 3) == ()


def test_point_config_sets_move_and_harmonics(preset):
    pc = point_config(preset, 3)
    assert pc.move.periods == 3 and pc.harmonics.k == (1.0, 2.0)
    assert pc.robust.payload_scales == (1.0,) and not pc.robust.enabled
    with pytest.raises(ConfigError, match="no harmonic fits"):
        point_config(replace(preset, frontier=replace(preset.frontier, k_candidates=(0.5,))), 3)


def test_shortest_below_needs_every_longer_move_below():
    pts = [(1.0, 0.5), (2.0, 0.03), (3.0, 0.07), (4.0, 0.02), (5.0, 0.01)]
    assert shortest_below(pts, 0.05) == 4.0          # the dip at 2.0 does not count
    assert shortest_below(pts, 0.6) == 1.0
    assert shortest_below(pts, 0.001) is None
    assert shortest_below(list(reversed(pts)), 0.05) == 4.0   # order of input irrelevant


def test_summarize_keys_on_synthetic_points():
    def point(n, ratio):
        return {"periods": n, "methods": {m: {"arrival_s": n + (1.0 if m in ("zvd", "ei") else 0.0),
                                              "ratio_nominal": ratio / 2, "ratio_worst_band": ratio} for m in METHODS}}
    s = summarize([point(2, 0.2), point(4, 0.04), point(8, 0.005)], (0.05, 0.03))
    assert set(s) == set(METHODS)
    assert s["zvd"]["0.05"] == {"nominal_s": 5.0, "band_s": 5.0}          # arrival = move + shaper
    assert s["computed_torque"]["0.03"] == {"nominal_s": 4.0, "band_s": 8.0}


def test_frontier_config_validation():
    with pytest.raises(ConfigError, match="frontier.periods"):
        config_from_dict({"frontier": {"periods": [2.5]}})
    with pytest.raises(ConfigError, match="frontier.bounds"):
        config_from_dict({"frontier": {"bounds": [1.5]}})
    with pytest.raises(ConfigError, match="unknown key"):
        config_from_dict({"frontier": {"speed": 1}})
    assert config_from_dict({"frontier": {"periods": [2, 4]}}).frontier.periods == (2, 4)


def test_cli_frontier_bad_input(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[frontier]\nperiods = [3]\nk_candidates = [0.5]\n")
    proc = subprocess.run([sys.executable, "-m", "codegen.cli", "frontier", "--config", str(bad), "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "no harmonic fits" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "codegen.cli", "frontier", "--workers", "0", "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "--workers" in proc.stderr
    assert not (tmp_path / "o").exists()


def test_small_frontier_end_to_end(tmp_path):
    """Two short move times in two worker processes: arrival bookkeeping and the written files."""
    cfg = tmp_path / "f.toml"
    # design_small's rate and servo (1 kHz, 1.5 Hz): a quarter of the preset's simulation work
    cfg.write_text("[control]\njoint_bandwidth_hz = 1.5\n[move]\nhold_s = 1.5\ncontrol_rate_hz = 1000.0\n"
                   "[frontier]\nperiods = [2, 3]\nband_stiffness_scales = [0.9, 1.1]\nrobust_exchange_rounds = 0\n")
    out = tmp_path / "fr"
    proc = subprocess.run([sys.executable, "-m", "codegen.cli", "frontier", "--config", str(cfg), "--out", str(out),
                           "--workers", "2"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "frontier: 2/2 done" in proc.stderr
    data = json.loads((out / "frontier.json").read_text())
    for key in ("f_n_hz", "points", "shortest_arrival_s", "bounds", "band_stiffness_scales", "wall_s"):
        assert key in data
    f = data["f_n_hz"]
    assert [p["periods"] for p in data["points"]] == [2, 3]
    for p in data["points"]:
        T = p["move_time_s"]
        assert abs(T - p["periods"] / f) < 1e-12
        # arrival = move time + the shaper's own length from f_N (ZV half a period, ZVD and EI one)
        shaper = {"computed_torque": 0.0, "invariant": 0.0, "robust": 0.0, "zv": 0.5 / f, "zvd": 1 / f, "ei": 1 / f}
        for m in METHODS:
            v = p["methods"][m]
            assert abs(v["arrival_s"] - (T + shaper[m])) < 1e-9, m
            assert set(v["plants"]) == {"0.9", "1", "1.1"}
            # the summary ratios are the nominal plant's and the worst of the band's rows
            assert v["ratio_nominal"] == v["plants"]["1"] and v["ratio_worst_band"] == max(v["plants"].values())
            assert all(0 < r < math.inf for r in v["plants"].values())
        assert abs(p["methods"]["zvd"]["shaper_s"] - 1 / f) < 1e-9
        assert abs(p["methods"]["zv"]["shaper_s"] - 0.5 / f) < 1e-9
    assert data["points"][1]["harmonics_k"] == [1.0, 2.0]      # only the k with 3 k integral
    assert (out / "frontier.png").stat().st_size > 10_000
    assert "Shortest arrival time" in (out / "frontier.md").read_text()
