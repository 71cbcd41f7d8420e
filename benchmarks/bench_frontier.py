"""Wall time of the move-time frontier with 1 and 2 worker processes.

    python benchmarks/bench_frontier.py [--periods 2 3 4 5 6 8] [--preset neusser2022]

With 1 worker the jobs run in this process and the C kernel uses OpenMP over the runs of
each batch; with 2 workers each process runs one move time with OMP_NUM_THREADS=1.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
os.environ.setdefault("INVCTL_CACHE_DIR", str(ROOT / ".invctl_cache"))

from codegen.design.config import load_preset  # noqa: E402
from codegen.design.frontier import run_frontier  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="neusser2022")
    ap.add_argument("--periods", type=int, nargs="+", default=[2, 3, 4, 5, 6, 8],
                    help="move times n/f_N (default: a short sweep; the preset's full sweep takes minutes)")
    args = ap.parse_args()
    cfg = load_preset(args.preset)
    cfg = replace(cfg, frontier=replace(cfg.frontier, periods=tuple(args.periods)))
    from codegen.model.arm import ArmModel
    ArmModel.get(*cfg.arm_params().n_modes)          # derivation and compilation are not part of the timing
    for workers in (1, 2):
        t = time.perf_counter()
        data = run_frontier(cfg, workers)
        wall = time.perf_counter() - t
        print(f"frontier, periods {list(args.periods)}: {workers} worker(s): {wall:.1f} s "
              f"(sum of per-point job times {sum(p['wall_s'] for p in data['points']):.1f} s)", flush=True)


if __name__ == "__main__":
    main()
