"""Move, fault, ENABLE, move back: the robust C controller through cffi on a plant.

    python benchmarks/bench_sequence.py DESIGN_DIR [--plant KEY=VALUE,...] [--settle S]

DESIGN_DIR is a robust design with DESIGN_DIR/c generated (``invctl generate``).  Runs the schedule
of ``verify_robust.sequence_schedule`` (a COMMAND fault 0.3 s into the hold, ENABLE 50 ms later, the
move back 0.1 s after that) in verify's closed loop and prints the state sequence, ENABLE's first
command against FAULT's last, the largest torque step as a fraction of the rate limit, and the
rigid tip's distance from the path's start from 1 s after the move back's arrival.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("design_dir")
    ap.add_argument("--plant", default="", help="verify's --plant keys (default: the nominal plant)")
    ap.add_argument("--settle", type=float, default=1.5, help="seconds run after the move back's arrival")
    args = ap.parse_args()
    from codegen.ctrlgen.emit import torque_limits_raw
    from codegen.ctrlgen.generate import Options, build_controller
    from codegen.ctrlgen.plants import PlantSpec, parse_plant
    from codegen.ctrlgen.verify import build
    from codegen.ctrlgen.verify_robust import closed_loop, max_tip_distance, sequence_schedule

    d = Path(args.design_dir)
    c = build_controller(d, Options())
    if c.structure != "robust":
        sys.exit("bench_sequence: the move back and ENABLE at the measured pose are the robust structure's")
    files = {p.name: p.read_text() for p in (d / "c").iterdir() if p.suffix in (".c", ".h")}
    ps = parse_plant(args.plant) if args.plant else PlantSpec()
    controls, ticks, at = sequence_schedule(c, args.settle)
    t = time.perf_counter()
    run = closed_loop(c, build(files), ps, ticks=ticks, controls=controls)
    wall = time.perf_counter() - t
    st = run["states"]
    changes = [int(st[0])] + [int(v) for a, v in zip(st, st[1:]) if v != a]
    u = run["u"].astype(np.int64)
    _, du_lim = torque_limits_raw(c)
    step = np.abs(np.diff(u, axis=0)).max(axis=0) / np.array(du_lim)
    model, pp = run["model"], run["plant_params"]
    start = c.spec.path.eval(0.0)[0]
    k1 = at["start_back"] + c.tables.move_ticks + int(c.opts.rate_hz)
    tail = run["x"][k1:, :model.n]
    err = max_tip_distance(model, pp, tail[::10], start) if len(tail) else None
    print(f"plant {args.plant or 'nominal'}: {ticks} ticks at {c.opts.rate_hz:g} Hz ({wall:.1f} s); returns "
          f"{[r for _, _, r in run['control_returns']]}; diverged {run['diverged']}")
    print(f"states {changes} (0 IDLE, 1 MOVE, 2 HOLD, 3 FAULT)")
    print(f"ENABLE's first command {u[at['enable']].tolist()}, FAULT's last {u[at['enable'] - 1].tolist()}")
    print(f"largest torque step / rate limit: {step[0]:.3g}, {step[1]:.3g}")
    print(f"tip from the path's start from 1 s after the move back: {err:.3g} m" if err is not None else
          "the run ended before 1 s after the move back")


if __name__ == "__main__":
    main()
