"""``invctl``: command-line entry point."""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from codegen import __version__


def _progress(quiet: bool):
    t0 = time.perf_counter()

    def say(msg: str) -> None:
        if not quiet:
            print(f"[{time.perf_counter() - t0:6.1f} s] {msg}", file=sys.stderr, flush=True)

    return say


def _load_cfg(args):
    from codegen.design.config import load_config, load_preset
    if args.config and args.preset:
        raise SystemExit("invctl: give either --preset or --config, not both")
    return load_config(args.config) if args.config else load_preset(args.preset or "neusser2022")


def _import_in_background(name: str):
    """Start importing module ``name`` on a thread; returns a function that waits for it and gives the
    module (or raises what the import raised).  For the design report's matplotlib: the design's
    simulations release the GIL, so the import runs beside them (``invctl design`` on the preset,
    eight interleaved pairs: 4.59-4.81 s, mean 4.66 s, against 4.58-5.24 s, mean 4.89 s, importing it first)."""
    import importlib
    import threading
    box: dict = {}

    def run() -> None:
        try:
            box["module"] = importlib.import_module(name)
        except BaseException as e:   # noqa: BLE001 - handed to the caller, who raises it
            box["error"] = e

    th = threading.Thread(target=run, name=f"import {name}", daemon=True)
    th.start()

    def get():
        th.join()
        if "error" in box:
            raise box["error"]
        return box["module"]
    return get


def cmd_design(args) -> int:
    from codegen.common.atomic import atomic_directory
    from codegen.design.pipeline import design
    from codegen.common.tasks import TaskPool, WorkersError
    report = _import_in_background("codegen.report.design_report")
    pool = TaskPool(args.workers, args.scheduler)     # checks the values; a cluster starts on entry
    cfg = _load_cfg(args)
    if getattr(args, "robust", False):
        from dataclasses import replace
        cfg = replace(cfg, robust=replace(cfg.robust, enabled=True))
    if pool.distributed and not cfg.robust.enabled:
        raise WorkersError("--workers/--scheduler distribute the robust design's plant batches: give --robust "
                           "(or [robust] enabled = true)")
    say = _progress(args.quiet)
    with pool:                                        # one cluster for all of the design's batches
        res = design(cfg, say, pool)
    say(f"writing {args.out}")
    write_design = report().write_design
    with atomic_directory(Path(args.out)) as tmp:
        write_design(res, tmp)
    s = res.summary
    print(f"f_N = {s['natural_frequency_hz']['psd']:.4f} Hz (eigen {s['natural_frequency_hz']['eigen']:.4f} Hz); "
          f"attenuation {s['attenuation_db']:.1f} dB; torque change {100 * s['torque_change_ratio']:.2f} %; "
          f"design written to {args.out}")
    return 0


def _joint_pair(option: str):
    """argparse type: 'A,B' -> (A, B), two positive finite numbers, or an error naming the option."""
    def parse(text: str) -> tuple[float, float]:
        parts = text.split(",")
        try:
            v = tuple(float(x) for x in parts)
        except ValueError:
            v = ()
        if len(v) != 2 or not all(math.isfinite(x) and x > 0 for x in v):
            raise argparse.ArgumentTypeError(f"{option} wants two positive numbers 'J1,J2' (joint 1, joint 2), got {text!r}")
        return v
    return parse


def cmd_generate(args) -> int:
    from codegen.ctrlgen.commands import generate, print_ops
    from codegen.ctrlgen.generate import Options
    opts = Options(args.numeric, args.rate_hz, args.target, args.safe_torque, args.specialize, args.harmonics,
                   args.max_gap_ticks, args.torque_limit, args.torque_rate_limit)
    out, ops, used, m4 = generate(args.design_dir, args.out, opts, _progress(args.quiet))
    print_ops(ops)
    print(f"controller ({args.numeric}, {used.rate_hz:g} Hz, {args.target}, {used.harmonics} harmonics) written to {out}")
    if m4 and "skipped" in m4:
        print(f"cortex-m4 estimate skipped: {m4['skipped']}")
    elif m4:
        cy = m4["cycles_per_step_estimate"]
        print(f"cortex-m4 estimate: {cy['median']} cycles per step (max {cy['max']}, {m4['steps']} steps of the nominal "
              f"loop) = {100 * m4['tick_budget_fraction']:.1f} % of a {used.rate_hz:g} Hz tick at {m4['cpu_hz'] / 1e6:g} MHz; "
              f"flash {m4['flash_bytes']} B, stack {m4['stack_bytes']} B")
        if m4["over_budget"]:
            print(f"warning: ivc_ctrl_step takes {100 * m4['tick_budget_fraction']:.1f} % of a tick, more than "
                  f"[target] max_tick_fraction = {m4['max_tick_fraction']:g} (invctl verify --target cortex-m4 "
                  "measures it on the verify vectors)", file=sys.stderr)
    return 0


def cmd_verify(args) -> int:
    from codegen.ctrlgen.commands import verify, verify_plant
    if args.plant is not None:
        res = verify_plant(args.design_dir, args.c_dir, args.plant, _progress(args.quiet))
        r = res["plant"]
        print(f"plant {args.plant} ({res['structure']} structure): "
              f"{'faulted at tick ' + str(r['first_fault_tick']) if r['faulted'] else 'unfaulted'}"
              f"{', saturation flag' if r['saturation_flag'] else ''}{', diverged' if r['diverged'] else ''}; "
              f"final position error {r['final_position_error_m']:.3g} m (bound 1e-4 m, from 1 s after arrival); "
              f"peak residual deflection {r['peak_beam_deflection_m']:.3g} m; max path error {r['max_path_error_m']:.3g} m")
        if r.get("below_computed_torque_db") is not None:
            print(f"  computed torque on this plant and loop: {r['computed_torque_peak_beam_deflection_m']:.3g} m; "
                  f"the controller {r['below_computed_torque_db']:.1f} dB below it")
        print(f"  {'ok  ' if res['ok'] else 'FAIL'} plant")
        return 0 if res["ok"] else 1
    if args.target is not None:
        from codegen.ctrlgen.commands import verify_target
        res = verify_target(args.design_dir, args.c_dir, args.target, _progress(args.quiet))
        for numeric in ("q31", "float32"):
            b = res[numeric]
            cy, ins = b["cycles_per_step_estimate"], b["instructions_per_step"]
            exact = (f"bit-exact mismatches {b['bit_exact_mismatches']}" if numeric == "q31" else
                     f"mismatches with the host float32 build {b['bit_exact_mismatches']}; torque error "
                     f"{b['max_rel_error']:.3g} of range (bound {b['bound_rel']:g})")
            print(f"cortex-m4 {numeric}: {exact}; instructions per step {ins['median']} (min {ins['min']}, max {ins['max']}); "
                  f"estimated cycles {cy['median']} (max {cy['max']}) = {100 * b['tick_budget_fraction']:.1f} % of a "
                  f"{res['rate_hz']:g} Hz tick at {res['cpu_hz'] / 1e6:g} MHz; flash {b['flash_bytes']} B "
                  f"(text {b['text_bytes']}, rodata {b['rodata_bytes']}), RAM {b['ram_bytes']} B, stack {b['stack_bytes']} B")
        for k, ok in res["checks"].items():
            print(f"  {'ok  ' if ok else 'FAIL'} {k}")
        return 0 if res["ok"] else 1
    mismatch = True if args.mismatch else (False if args.no_mismatch else None)
    res = verify(args.design_dir, args.c_dir, _progress(args.quiet), sanitize=not args.no_sanitize, mismatch=mismatch)
    cl = res["closed_loop"]
    print(f"bit-exact mismatches {res['bit_exact_mismatches']}; torque error {res['max_abs_error_nm']:.3g} N m "
          f"({res['max_rel_error']:.3g} of range); closed loop path error {cl['max_path_error_m']:.3g} m, "
          f"peak residual deflection {cl['peak_beam_deflection_m']:.3g} m (design {cl['design_peak_beam_deflection_m']:.3g} m, "
          f"{cl['deflection_vs_design_db']:+.2f} dB; float sampled loop {cl['float_sampled_loop']['peak_beam_deflection_m']:.3g} m)")
    if "mismatch_summary" in res:
        ms = res["mismatch_summary"]
        print(f"mismatch grid: {ms['plants']} plants, all stable {ms['all_stable']}, none faulted {ms['none_faulted']}, "
              f"worst final position error {ms['worst_final_position_error_m']:.3g} m ({ms['seconds']:.0f} s)")
    for k, ok in res["checks"].items():
        print(f"  {'ok  ' if ok else 'FAIL'} {k}")
    return 0 if res["ok"] else 1


def cmd_frontier(args) -> int:
    from codegen.common.atomic import atomic_directory
    from codegen.design.frontier import run_frontier
    from codegen.report.frontier_report import write_frontier
    cfg = _load_cfg(args)
    say = _progress(args.quiet)
    data = run_frontier(cfg, args.workers, say, scheduler=args.scheduler)
    say(f"writing {args.out}")
    with atomic_directory(Path(args.out)) as tmp:
        write_frontier(data, tmp)
    for m, v in data["shortest_arrival_s"].items():
        print(m, " ".join(f"<= {b}: band {v[b]['band_s']}" for b in v))
    print(f"frontier written to {args.out} ({data['wall_s']:.1f} s)")
    return 0


def cmd_sweep(args) -> int:
    from codegen.common.atomic import atomic_directory
    from codegen.common.tasks import check_workers, run_tasks
    from codegen.design.sweep import load_grid
    from codegen.report.sweep_report import design_point, write_point, write_sweep
    check_workers(args.workers, args.scheduler)     # before the grid's designs start
    grid = load_grid(args.grid)                      # every point validated: nothing runs on a bad grid
    say = _progress(args.quiet)
    backend = (f"Dask scheduler {args.scheduler}" if args.scheduler else
               f"a local Dask cluster of {args.workers} workers" if args.workers > 1 else "this process")
    say(f"sweep: {len(grid.points)} designs ({' x '.join(str(len(v)) for v in grid.values)}) on {backend}")
    t0 = time.perf_counter()
    # each point's folder is written as it finishes (into the new directory, which replaces
    # --out only when the whole sweep is done): a large grid's PNGs never sit in memory together
    with atomic_directory(Path(args.out)) as tmp:
        results = run_tasks(design_point, [(p.config, f"{Path(args.grid).stem}-{p.folder}") for p in grid.points],
                            workers=args.workers, scheduler=args.scheduler, label="sweep",
                            names=[f"point {p.folder}: {p.label}" for p in grid.points],
                            say=None if args.quiet else say, on_result=lambda i, r: write_point(grid, i, r, tmp))
        execution = {"backend": backend, "workers": args.workers, "scheduler": args.scheduler,
                     "wall_s": time.perf_counter() - t0}
        say(f"writing {args.out}")
        data = write_sweep(grid, results, execution, tmp)
    failed = [p for p in data["points"] if "error" in p]
    for p in data["points"]:
        what = (f"refused: {p['error']}" if "error" in p else
                f"attenuation {p['attenuation_db']:.1f} dB, torque change {100 * p['torque_change_ratio']:.2f} %")
        print(f"{p['index']:03d} {', '.join(f'{k}={v}' for k, v in p['values'].items())}: {what}")
    print(f"sweep of {len(data['points'])} points written to {args.out} ({execution['wall_s']:.1f} s)"
          + (f"; {len(failed)} refused by the design (exit 1)" if failed else ""))
    return 1 if failed else 0


def cmd_hil(args) -> int:
    from hil.harness import run_hil
    if args.sequence and (args.fault or args.duration is not None):
        print("error: invctl hil --sequence runs its own schedule (move, STOP, ENABLE, move back): it takes no "
              "--fault or --duration", file=sys.stderr)
        return 2
    res = run_hil(args.design_dir, args.mode, args.channel, args.fault, args.duration, fd=not args.classic,
                  say=_progress(args.quiet), plant=args.plant, sequence=args.sequence)
    cl = res["closed_loop"] or {}
    fr = res["frames"]

    def m(key: str, src: dict | None = None) -> str:
        v = (cl if src is None else src).get(key)
        return "n/a" if v is None else f"{v:.3g} m"
    print(f"HIL {res['mode']} via {res['vcan']}: frames sent {fr['sent']}, received {fr['received']}, "
          f"classes {fr['rx_class']}; path error {m('max_path_error_m')}, "
          f"peak residual deflection {m('peak_beam_deflection_m')} "
          f"(design {res['closed_loop_reference']['design_peak_beam_deflection_m']:.3g} m); "
          f"results in {args.design_dir}/hil/")
    sq = res.get("sequence")
    if sq:
        print(f"sequence {' '.join(sq['states'])}: largest torque step {sq['max_torque_step_nm'][0]:.4g}, "
              f"{sq['max_torque_step_nm'][1]:.4g} N m (limit {sq['torque_step_limit_nm'][0]:.4g}, "
              f"{sq['torque_step_limit_nm'][1]:.4g} per tick); back at the start within {sq['start_error_m']:.3g} m")
    vm = cl.get("verify_metrics")
    if vm:
        vs = cl.get("db_vs_verify_plant")
        print(f"plant {res['plant']['spec'] or 'nominal'} ({res['structure']} structure): verify's figures of the HIL "
              f"trajectory: peak residual deflection {m('peak_beam_deflection_m', vm)}, final position error "
              f"{m('final_position_error_m', vm)}"
              f"{' (the run ended before 1 s after arrival)' if vm.get('final_position_error_m') is None else ''}; "
              + (f"{vs:+.2f} dB against verify's row for this plant" if vs is not None
                 else "no verify_plant.json for this plant to compare with ('invctl verify DIR --plant ...')"))
    if res["mode"] == "realtime":
        print(f"latency us {res['latency_us']}, missed deadlines {res['missed_deadlines']}")
    return 0


def _add_workers(p: argparse.ArgumentParser, what: str) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, default=1,
                   help=f"run the {what} on a local Dask cluster of N single-threaded worker processes (default 1: "
                        "in this process)")
    g.add_argument("--scheduler", metavar="ADDRESS",
                   help="run them on an existing Dask cluster, e.g. tcp://HOST:8786 (workers need invctl installed)")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="invctl",
        description="Invariant harmonic control of a flexible two-link arm: offline design, "
                    "fixed-point C generation, verification and SocketCAN HIL.",
    )
    ap.add_argument("--version", action="version", version=f"invctl {__version__}")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    d = sub.add_parser("design", help="run the offline design and write design.json, report.md and figures",
                       description="Model, natural motion, invariant harmonics (optimized), baselines "
                                   "(computed torque, ZV/ZVD shaping) and robustness sweep; writes DIR/design.json, "
                                   "DIR/report.md and its PNG figures. DIR is replaced as a whole or not at all.")
    d.add_argument("--preset", help="built-in preset (default: neusser2022)")
    d.add_argument("--config", help="TOML configuration file")
    d.add_argument("--out", required=True, help="output directory")
    d.add_argument("--quiet", action="store_true", help="no progress messages")
    d.add_argument("--robust", action="store_true",
                   help="also design the amplitudes against the [robust] plant set (method 'robust')")
    _add_workers(d, "robust design's plant batches (model set and screening grid)")
    d.set_defaults(func=cmd_design)
    g = sub.add_parser("generate", help="emit the controller C sources from DESIGN_DIR/design.json")
    g.add_argument("design_dir")
    g.add_argument("--numeric", default="q31", choices=["q31", "float32"])
    g.add_argument("--rate-hz", type=float, default=None,
                   help="control rate (default and only accepted value: the design's control.rate_hz)")
    g.add_argument("--target", default="host", choices=["host", "cortex-m4"])
    g.add_argument("--safe-torque", default="hold", choices=["zero", "hold"])
    g.add_argument("--specialize", action="store_true",
                   help="q31: constant-shift straight-line code instead of generic primitive calls "
                        "(fewer instructions per step, much slower to compile)")
    g.add_argument("--harmonics", default="auto", choices=["auto", "nominal", "robust"],
                   help="amplitude set for the tables: robust (from 'invctl design --robust'), nominal, or auto "
                        "(robust where the design has it; default); generate.json records the choice")
    g.add_argument("--max-gap-ticks", type=int, default=2,
                   help="largest sensor-tick advance the controller bridges (lost ticks + 1, 1..16; default 2, "
                        "the node's E2E max_delta); beyond it: WATCHDOG fault")
    g.add_argument("--torque-limit", type=_joint_pair("--torque-limit"), metavar="J1,J2",
                   help="per-joint torque limit [N m]; beyond it: TORQUE_LIMIT fault (default 1.5x the design's "
                        "torque envelope, design.json torque_envelope_nm)")
    g.add_argument("--torque-rate-limit", type=_joint_pair("--torque-rate-limit"), metavar="J1,J2",
                   help="per-joint torque-rate limit [N m/s]; a larger step: TORQUE_RATE fault; FAULT ramps to its "
                        "safe torque at this rate (default: the torque limit in 2 ms)")
    g.add_argument("--out", help="output directory (default DESIGN_DIR/c)")
    g.add_argument("--quiet", action="store_true")
    g.set_defaults(func=cmd_generate)
    v = sub.add_parser("verify", help="build and verify the generated controller; writes DESIGN_DIR/verify.json")
    v.add_argument("design_dir")
    v.add_argument("--c-dir", help="generated sources (default DESIGN_DIR/c)")
    v.add_argument("--no-sanitize", action="store_true")
    v.add_argument("--plant", metavar="KEY=VALUE,...",
                   help="only run the C closed loop on a perturbed plant (keys: stiffness_scale, payload_scale, "
                        "damping_scale, delay_ticks, encoder_counts_per_rev, seed); exit 0 when unfaulted, "
                        "unsaturated and the final position error is <= 1e-4 m from 1 s after arrival; "
                        "writes DESIGN_DIR/verify_plant.json")
    v.add_argument("--target", choices=["cortex-m4"],
                   help="only build the controller for the target (both numerics) and run it in an emulator "
                        "(Unicorn): bit-exactness, estimated cycles per step against [target] cpu_hz and "
                        "max_tick_fraction, flash, RAM and stack; adds cortex_m4 to DESIGN_DIR/verify.json")
    mm = v.add_mutually_exclusive_group()
    mm.add_argument("--mismatch", action="store_true",
                    help="run the plant-mismatch grid (default for robust designs; opt-in for exact ones)")
    mm.add_argument("--no-mismatch", action="store_true", help="skip the plant-mismatch grid")
    v.add_argument("--quiet", action="store_true")
    v.set_defaults(func=cmd_verify)
    f = sub.add_parser("frontier", help="residual ratio against arrival time for every method (move-time sweep)",
                       description="Sweeps the move time (config [frontier]) and writes DIR/frontier.json, "
                                   "DIR/frontier.png and DIR/frontier.md. DIR is replaced as a whole or not at all.")
    f.add_argument("--preset", help="built-in preset (default: neusser2022)")
    f.add_argument("--config", help="TOML configuration file")
    f.add_argument("--out", required=True, help="output directory")
    _add_workers(f, "move times")
    f.add_argument("--quiet", action="store_true", help="no progress messages")
    f.set_defaults(func=cmd_frontier)
    w = sub.add_parser("sweep", help="one design per point of a grid over config values (serial or on Dask)",
                       description="Reads GRID.toml ([base] preset or config; [grid] \"section.field\" = [values], "
                                   "the product is swept), validates every point, designs each and writes "
                                   "DIR/points/NNN/ (a design folder each), DIR/sweep.json, DIR/sweep.md and "
                                   "DIR/sweep.png. DIR is replaced as a whole or not at all.")
    w.add_argument("grid", help="grid file (TOML)")
    w.add_argument("--out", required=True, help="output directory")
    _add_workers(w, "grid points")
    w.add_argument("--quiet", action="store_true", help="no progress messages")
    w.set_defaults(func=cmd_sweep)
    h = sub.add_parser("hil", help="run the generated controller on SocketCAN (vcan) against the plant simulator",
                       description="Builds the node from DESIGN_DIR/c (run 'invctl generate' first), runs it on vcan "
                                   "(natively, or inside User-Mode Linux where the kernel has no CAN) against the "
                                   "Python plant and writes DESIGN_DIR/hil/: hil.json, bus.log, bus.asc, bus.dbc, hil.png.")
    h.add_argument("design_dir")
    h.add_argument("--mode", default="lockstep", choices=["lockstep", "realtime"])
    h.add_argument("--channel", default="vcan0")
    h.add_argument("--fault", help="fault injection, e.g. 'drop:0.02,corrupt:0.01,silence:2.0-2.3'")
    h.add_argument("--duration", type=float, help="seconds of simulated time (default: move + hold)")
    h.add_argument("--classic", action="store_true", help="classic CAN instead of CAN FD (checked against bus load)")
    h.add_argument("--plant", metavar="KEY=VALUE,...",
                   help="run the plant simulator on a perturbed plant, same keys and limits as 'invctl verify --plant' "
                        "(stiffness_scale, payload_scale, damping_scale, delay_ticks, encoder_counts_per_rev, seed); "
                        "the run is compared with DESIGN_DIR/verify_plant.json when that is for the same plant")
    h.add_argument("--sequence", action="store_true",
                   help="robust structure: a move, STOP in the hold (a COMMAND fault), ENABLE, and the move back; "
                        "fails unless the states are MOVE HOLD FAULT HOLD MOVE HOLD, no torque step exceeds the "
                        "rate limit and the arm arrives back at the path's start")
    h.add_argument("--quiet", action="store_true")
    h.set_defaults(func=cmd_hil)
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        return args.func(args)
    except Exception as e:
        code = _error_exit_code(e)
        if code is None:
            raise
        return code


def _error_exit_code(e: Exception) -> int | None:
    """The exit code of an error invctl explains (its message printed), None for a bug. The error
    classes are imported here, not at start: a command pays only for the modules it uses (the
    design's natural motion, the HIL's cantools), and an error's module is loaded once it is raised."""
    from codegen.design.config import ConfigError
    from codegen.design.problem import DesignError
    from codegen.model.zero_dynamics import UnstableZeroDynamics
    from codegen.ctrlgen.spec import GenerateError
    from codegen.control.sim import SimulationError
    from hil.busload import BusLoadError
    from hil.build_node import BuildError
    from codegen.ctrlgen.manifest import ManifestError
    from hil.faults import FaultSpecError
    from hil.harness import HilError
    from hil.vcan import VcanUnavailable
    from codegen.common.tasks import TaskError, WorkersError
    if isinstance(e, (ConfigError, DesignError, UnstableZeroDynamics, GenerateError, BusLoadError, FaultSpecError,
                      ManifestError, WorkersError)):
        print(f"invctl: error: {e}", file=sys.stderr)
        return 2
    if isinstance(e, (TaskError, HilError, BuildError, VcanUnavailable)):
        print(f"invctl: error: {e}", file=sys.stderr)
        return 3
    if isinstance(e, SimulationError):
        print(f"invctl: error: {e}. The closed loop diverged: with a sampled controller "
              "(move.control_rate_hz) light actuators need a higher rate or more reflected rotor "
              "inertia (model.base_rotor_inertia_kgm2, model.elbow_rotor_inertia_kgm2)", file=sys.stderr)
        return 2
    return None


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
