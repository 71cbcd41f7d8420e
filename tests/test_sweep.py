"""`invctl sweep`: grid validation (every bad grid refused by name before any design runs), the
written folder, and a 2-worker Dask LocalCluster giving the serial run's results bit for bit."""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from codegen.cli import main
from codegen.design.sweep import MAX_POINTS, GridError, load_grid

FIXTURES = Path(__file__).resolve().parent / "fixtures"
# design_small's config (1 kHz, 1.5 Hz servo, short robustness sweep), shortened further: the
# sweep test designs each point twice
BASE_CONFIG = (FIXTURES / "design_small" / "config.toml").read_text().replace("periods = 4", "periods = 2")
# the 2-point grid designed twice: no robustness rows beyond the nominal plant (ZVD stays, as a method)
LEAN_CONFIG = (BASE_CONFIG.replace("stiffness_scales = [1.1]", "stiffness_scales = []")
               .replace("damping_scales = [0.5]", "damping_scales = []").replace("delay_ticks = [2]", "delay_ticks = []"))


def _grid(tmp_path: Path, text: str, base: str | None = None) -> Path:
    if base is not None:
        (tmp_path / "base.toml").write_text(base)
    p = tmp_path / "grid.toml"
    p.write_text(text)
    return p


BAD = [
    # (grid text, base config text or None, what the message must name)
    ("[grid]\n\"model.payload_mass_kg\" = [1.0]\n", None, "[base] is missing"),
    ("[base]\npreset = \"neusser2022\"\nconfig = \"x.toml\"\n[grid]\n\"move.periods\" = [4]\n", None, "exactly one"),
    ("[base]\npreset = \"nope\"\n[grid]\n\"move.periods\" = [4]\n", None, "unknown preset 'nope'"),
    ("[base]\nconfig = \"missing.toml\"\n[grid]\n\"move.periods\" = [4]\n", None, "does not exist"),
    ("[base]\npreset = \"neusser2022\"\nseed = 3\n[grid]\n\"move.periods\" = [4]\n", None, "unknown key(s) seed"),
    ("[base]\npreset = \"neusser2022\"\n", None, "[grid] is missing"),
    ("[base]\npreset = \"neusser2022\"\n[grid]\n", None, "[grid] is missing or empty"),
    ("[base]\npreset = \"neusser2022\"\n[grid]\n\"model.payload_kg\" = [1.0]\n", None,
     "grid key 'model.payload_kg': model has no field 'payload_kg'"),
    ("[base]\npreset = \"neusser2022\"\n[grid]\n\"modl.payload_mass_kg\" = [1.0]\n", None,
     "the config has no field 'modl'"),
    ("[base]\npreset = \"neusser2022\"\n[grid]\n\"model.link1\" = [1.0]\n", None, "names a table"),
    ("[base]\npreset = \"neusser2022\"\n[grid]\nmodel.payload_mass_kg = [1.0]\n", None, "is a table: quote"),
    ("[base]\npreset = \"neusser2022\"\n[grid]\n\"move.periods\" = 4\n", None, "non-empty list"),
    ("[base]\npreset = \"neusser2022\"\n[grid]\n\"move.periods\" = []\n", None, "non-empty list"),
    ("[base]\npreset = \"neusser2022\"\n[grid]\n\"move.periods\" = [4, 6, 4]\n", None, "lists 4 twice"),
    ("[base]\npreset = \"neusser2022\"\n[grid]\n\"move.periods\" = [4]\n[extra]\n", None, "unknown table(s) extra"),
    ("[base]\npreset = \"neusser2022\"\n[grid]\n\"move.periods\" = [4, 5]\n\"model.payload_mass_kg\" = [1.0, -2.0]\n",
     None, "grid point 1 (move.periods = 4, model.payload_mass_kg = -2.0): model.payload_mass_kg"),
    ("[base]\npreset = \"neusser2022\"\n[grid]\n\"move.periods\" = [\"four\"]\n", None, "move.periods: must be an integer"),
    ("[base]\nconfig = \"base.toml\"\n[grid]\n\"path.span_rad\" = [1.0, 40.0]\n", "[move]\nperiods = 4\n",
     "grid point 1 (path.span_rad = 40.0)"),
    ("[base]\npreset = \"neusser2022\"\n[grid]\n\"move.periods\" = [" + ", ".join(str(i) for i in range(2, 40)) + "]\n"
     "\"model.payload_mass_kg\" = [" + ", ".join(f"{0.1 * i:.1f}" for i in range(1, 40)) + "]\n", None,
     f"more than {MAX_POINTS}"),
    ("[base]\npreset = \"neusser2022\"\n[grid\n", None, "not valid TOML"),
    ("[base]\npreset = \"neusser2022\"\n[grid]\n\"move.periods\" = [4, 5]\n", None,
     "grid point 1 (move.periods = 5): harmonic(s) k = 0.5, 2.5 do not fit a move of 5"),
]


@pytest.mark.parametrize("text,base,needle", BAD, ids=[f"bad{i}" for i in range(len(BAD))])
def test_bad_grid_is_refused_naming_what_is_wrong(tmp_path, text, base, needle):
    g = _grid(tmp_path, text, base)
    with pytest.raises(GridError) as e:
        load_grid(g)
    assert needle in str(e.value) and "grid.toml" in str(e.value)


def test_bad_grid_on_the_cli_exits_2_and_writes_nothing(tmp_path, capsys):
    g = _grid(tmp_path, "[base]\npreset = \"neusser2022\"\n[grid]\n\"model.payload_mass_kg\" = [1.0, 0.0]\n")
    out = tmp_path / "out"
    assert main(["sweep", str(g), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "grid point 1" in err and "payload_mass_kg" in err
    assert not out.exists()
    for args, needle in ((["--workers", "0"], "--workers must be"), (["--scheduler", "localhost"], "tcp://HOST:8786")):
        assert main(["sweep", str(g), "--out", str(out), *args]) == 2
        assert needle in capsys.readouterr().err
        assert not out.exists()
    assert not list(tmp_path.glob(".out.tmp-*"))


def test_grid_points_are_the_product_in_key_order(tmp_path):
    g = _grid(tmp_path, "[base]\nconfig = \"base.toml\"\n[grid]\n\"move.periods\" = [2, 4]\n"
                        "\"model.link1.EI_Nm2\" = [250, 300.5]\n\"control.structure\" = [\"robust\"]\n", BASE_CONFIG)
    grid = load_grid(g)
    assert [p.values for p in grid.points] == [
        {"move.periods": a, "model.link1.EI_Nm2": b, "control.structure": "robust"}
        for a in (2, 4) for b in (250, 300.5)]
    for p in grid.points:
        assert p.config["move"]["periods"] == p.values["move.periods"]
        assert p.config["model"]["link1"]["EI_Nm2"] == float(p.values["model.link1.EI_Nm2"])
        assert p.config["move"]["control_rate_hz"] == 1000.0          # the base's, not the preset's
    assert grid.base["config"].endswith("base.toml")


def _strip_walls(design: dict) -> dict:
    design = json.loads(json.dumps(design))
    design.get("optimizer", {}).pop("wall_s", None)
    return design


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """The same 2-point grid serially and on a 2-worker LocalCluster."""
    d = tmp_path_factory.mktemp("sweep")
    (d / "base.toml").write_text(LEAN_CONFIG)
    g = d / "grid.toml"
    g.write_text("[base]\nconfig = \"base.toml\"\n[grid]\n\"model.payload_mass_kg\" = [0.5, 0.8]\n")
    serial, dist = d / "serial", d / "dask"
    assert main(["sweep", str(g), "--out", str(serial), "--quiet"]) == 0
    assert main(["sweep", str(g), "--out", str(dist), "--workers", "2", "--quiet"]) == 0
    return serial, dist


def test_sweep_writes_a_design_folder_per_point_and_its_summary(two_runs):
    serial, _ = two_runs
    data = json.loads((serial / "sweep.json").read_text())
    assert data["schema_version"] == 1 and data["grid"] == {"model.payload_mass_kg": [0.5, 0.8]}
    assert [p["values"] for p in data["points"]] == [{"model.payload_mass_kg": 0.5}, {"model.payload_mass_kg": 0.8}]
    for p in data["points"]:
        folder = serial / p["folder"]
        design = json.loads((folder / "design.json").read_text())
        assert design["config"]["model"]["payload_mass_kg"] == p["values"]["model.payload_mass_kg"]
        assert p["attenuation_db"] == design["attenuation_db"]
        ct = design["residual"]["computed_torque"]
        assert p["methods"]["computed_torque"]["ratio"] == ct["peak_beam_deflection_m"] / ct["peak_dynamic_deflection_m"]
        assert {"computed_torque", "invariant", "zvd"} <= set(p["methods"])
        assert (folder / "report.md").is_file() and (folder / "residual.png").stat().st_size > 5_000
    # a heavier payload is a different design: the figures follow the point, not a copy
    a, b = data["points"]
    assert a["f_n_hz"] != b["f_n_hz"] and a["duration_s"] != b["duration_s"]
    assert (serial / "sweep.png").stat().st_size > 10_000
    md = (serial / "sweep.md").read_text()
    assert "| [000](points/000/report.md) | 0.5 |" in md and "`model.payload_mass_kg`" in md


def test_dask_cluster_gives_the_serial_results_bit_for_bit(two_runs):
    serial, dist = two_runs
    s, d = (json.loads((x / "sweep.json").read_text()) for x in two_runs)
    assert d["execution"]["workers"] == 2 and "Dask" in d["execution"]["backend"]
    for a, b in zip(s["points"], d["points"]):
        a, b = dict(a), dict(b)
        a.pop("wall_s"), b.pop("wall_s")
        assert a == b
        da = json.loads((serial / a["folder"] / "design.json").read_text())
        db = json.loads((dist / b["folder"] / "design.json").read_text())
        assert _strip_walls(da) == _strip_walls(db)
        # the report differs only in the optimizer's wall time
        ra, rb = ((x / a["folder"] / "report.md").read_text() for x in (serial, dist))
        wall = re.compile(r"\d+\.\d+ s, end-of")
        assert len(wall.findall(ra)) == 1 and wall.sub("", ra) == wall.sub("", rb)


def test_a_point_the_design_refuses_is_recorded_and_the_rest_is_written(tmp_path):
    """payload 1.5 kg needs more servo damping than 2 ticks of delay margin allow at 1 kHz (a
    DesignError): that point is recorded with the design's message, the other is designed, exit 1."""
    g = _grid(tmp_path, "[base]\nconfig = \"base.toml\"\n[grid]\n\"model.payload_mass_kg\" = [1.5, 0.5]\n",
              LEAN_CONFIG)
    out = tmp_path / "out"
    assert main(["sweep", str(g), "--out", str(out), "--quiet"]) == 1
    data = json.loads((out / "sweep.json").read_text())
    bad, good = data["points"]
    assert "DesignError" in bad["error"] and "delay margin" in bad["error"] and bad["folder"] is None
    assert not (out / "points" / "000").exists() and (out / good["folder"] / "design.json").is_file()
    assert "refused: DesignError" in (out / "sweep.md").read_text()


def _slow_square(x: float) -> float:
    import time
    time.sleep(0.3 if x == 0 else 0.0)     # the first task finishes last
    if x < 0:
        raise ValueError(f"negative {x}")
    return x * x


@pytest.mark.parametrize("where", ["here", "cluster"])
def test_run_tasks_keeps_the_input_order_and_names_a_failing_task(where, request):
    from codegen.common.tasks import TaskError, run_tasks
    kw = {"scheduler": request.getfixturevalue("scheduler")} if where == "cluster" else {}
    lines: list[str] = []
    assert run_tasks(_slow_square, [(0.0,), (2.0,), (3.0,)], label="sq", say=lines.append, **kw) == [0.0, 4.0, 9.0]
    assert len(lines) == 3 and lines[-1].startswith("sq: 3/3 done")
    with pytest.raises(TaskError, match=r"point b: ValueError: negative -1.0"):
        run_tasks(_slow_square, [(1.0,), (-1.0,)], names=["point a", "point b"], **kw)


def _timed(x: float, sleep: float) -> tuple[float, float, float]:
    import time
    t0 = time.time()
    time.sleep(sleep)
    return x, t0, time.time()


@pytest.mark.parametrize("where", ["here", "cluster"])
def test_costliest_tasks_start_first_on_a_cluster_and_results_keep_their_order(where, request):
    """With ``cost``: on the 2 workers the two costliest tasks start first and every later one only as
    a worker frees up, the costliest left first (longest processing time first); here, in order."""
    from codegen.common.tasks import run_tasks
    kw = {"scheduler": request.getfixturevalue("scheduler")} if where == "cluster" else {}
    sleeps = [0.05, 0.6, 0.1, 0.4, 0.05, 0.2]
    out = run_tasks(_timed, [(float(i), s) for i, s in enumerate(sleeps)], cost=sleeps, **kw)
    assert [o[0] for o in out] == [float(i) for i in range(len(sleeps))]
    starts = [o[1] for o in out]
    if where == "here":
        assert starts == sorted(starts)
        return
    by_start = sorted(range(len(sleeps)), key=lambda i: starts[i])
    assert set(by_start[:2]) == {1, 3}                 # the two costliest, at once
    later = by_start[2:]
    assert [sleeps[i] for i in later] == sorted((sleeps[i] for i in later), reverse=True)
    # nothing later starts before the first of the two finished (one task per worker thread)
    assert min(starts[i] for i in later) >= min(out[1][2], out[3][2]) - 0.02
    with pytest.raises(ValueError, match="2 costs for 3 tasks"):
        run_tasks(_timed, [(0.0, 0.0)] * 3, cost=[1.0, 2.0], **kw)


def test_an_unreachable_scheduler_is_named(monkeypatch):
    from codegen.common import tasks
    from codegen.common.tasks import TaskError, run_tasks
    monkeypatch.setattr(tasks, "CONNECT_TIMEOUT_S", 1.0)
    with pytest.raises(TaskError, match="cannot reach the Dask scheduler at tcp://127.0.0.1:9"):
        run_tasks(_slow_square, [(1.0,)], scheduler="tcp://127.0.0.1:9")


@pytest.mark.parametrize("workers,scheduler,needle", [(0, None, "--workers must be"), (True, None, "--workers must be"),
                                                      (2, "tcp://h:8786", "not both"), (1, "h:8786", "tcp://HOST:8786")])
def test_bad_workers_or_scheduler_is_refused(workers, scheduler, needle):
    from codegen.common.tasks import WorkersError, check_workers
    with pytest.raises(WorkersError, match=needle):
        check_workers(workers, scheduler)


@pytest.fixture(scope="module")
def scheduler():
    """A 2-worker LocalCluster of the kind `--workers 2` starts, reached by address (`--scheduler`)."""
    from dask.distributed import LocalCluster
    from codegen.common.tasks import WORKER_ENV
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                      env=dict(WORKER_ENV), silence_logs=40) as cluster:
        yield cluster.scheduler_address


def test_robust_design_on_a_cluster_equals_the_serial_one(scheduler):
    """`invctl design --robust --scheduler ADDR` (and --workers): the model set's and screening grid's
    plant batches run as tasks, each worker rebuilding the problem from the config; the robust
    design is the serial one bit for bit."""
    from dataclasses import replace
    from codegen.design.config import config_from_dict
    from codegen.design.problem import prepare
    from codegen.common.tasks import TaskPool
    from codegen.design.robust import robust_design
    import tomllib
    cfg = config_from_dict(tomllib.loads(BASE_CONFIG))
    rc = replace(cfg.robust, enabled=True, stiffness_scales=(0.9, 1.1), payload_scales=(1.0,), exchange_rounds=1,
                 screen_stiffness_step=0.1, screen_payload_step=0.1)
    problem = prepare(replace(cfg, robust=rc))[0]
    serial = robust_design(problem, rc)
    with TaskPool(scheduler=scheduler) as pool:
        dist = robust_design(problem, rc, pool=pool)
    assert serial.simulations == dist.simulations > 0 and len(serial.screening) >= 3
    assert np.array_equal(serial.reference.amplitude_vector(), dist.reference.amplitude_vector())
    assert np.any(serial.reference.amplitude_vector() != 0)
    for key in ("models", "added_models", "screening", "history", "harmonics_k", "predicted_torque_change"):
        assert getattr(serial, key) == getattr(dist, key), key


def test_workers_without_a_robust_design_are_refused(tmp_path):
    assert main(["design", "--config", str(FIXTURES / "design_small" / "config.toml"), "--out", str(tmp_path / "o"),
                 "--workers", "2", "--quiet"]) == 2
    assert not (tmp_path / "o").exists()


def test_a_failing_point_leaves_nothing_half_written(tmp_path, monkeypatch, capsys):
    """Points are written as they finish, into the directory that replaces --out only at the end: a
    task that fails (a bug, not a design refusal) after another point was written leaves neither
    --out nor a temporary directory, and exits 3 naming the point."""
    from codegen.report import sweep_report
    calls = []

    def fake(config, name):
        calls.append(name)
        if len(calls) == 2:
            raise RuntimeError("kernel exploded")
        return {"metrics": {}, "files": {"design.json": b"{}"}, "wall_s": 0.0}

    monkeypatch.setattr(sweep_report, "design_point", fake)
    g = _grid(tmp_path, "[base]\nconfig = \"base.toml\"\n[grid]\n\"model.payload_mass_kg\" = [0.5, 0.6, 0.7]\n",
              LEAN_CONFIG)
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("an earlier sweep")
    assert main(["sweep", str(g), "--out", str(out), "--quiet"]) == 3
    assert "point 001" in capsys.readouterr().err and len(calls) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["base.toml", "grid.toml", "out"]
    assert [p.name for p in out.iterdir()] == ["keep.txt"]     # the earlier result untouched


def test_a_task_pool_keeps_one_local_cluster_for_all_its_batches():
    """`design --robust --workers N` opens one pool for the whole design: every batch runs on the
    same LocalCluster (a cluster per batch cost seconds each), and it is closed on exit."""
    from codegen.common.tasks import TaskPool
    with TaskPool(workers=2) as pool:
        addr = pool._client.scheduler.address
        assert pool.map(_slow_square, [(2.0,), (3.0,)]) == [4.0, 9.0]
        assert pool.map(_slow_square, [(4.0,)]) == [16.0] and pool._client.scheduler.address == addr
        cluster = pool._cluster
    assert pool._client is None and cluster.status.name == "closed"
    with pytest.raises(RuntimeError, match="outside its with block"):
        pool.map(_slow_square, [(1.0,)])


def test_the_eta_weighs_finished_tasks_by_their_cost(monkeypatch):
    """After the costliest of three tasks (cost 8 of 10, 8 s), 2 s are left, not 16 s."""
    from codegen.common import tasks
    clock = iter([0.0, 8.0, 9.0, 10.0])
    monkeypatch.setattr(tasks.time, "perf_counter", lambda: next(clock))
    lines: list[str] = []
    p = tasks._Progress(3, "frontier", lines.append, cost=[8.0, 1.0, 1.0])
    for name, c in (("a", 8.0), ("b", 1.0), ("c", 1.0)):
        p.step(name, c)
    assert [ln.split("ETA ")[1] for ln in lines] == ["2 s)", "1 s)", "0 s)"]
    clock = iter([0.0, 8.0])
    lines.clear()
    q = tasks._Progress(3, "points", lines.append)           # no cost: counted by tasks
    q.step("a")
    assert lines == ["points: 1/3 done (a; ETA 16 s)"]
