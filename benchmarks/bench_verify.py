"""Wall time of `invctl verify` on a generated design, against its kernel-bound estimate.

    python benchmarks/bench_verify.py DESIGN_DIR [--runs N]

Runs ``invctl verify DESIGN_DIR`` N times (default 3) as a user would (a fresh process each), and
prints each run's wall time, verify's own ``seconds`` and the mismatch grid's share.  The
kernel-bound estimate is the simulation work verify cannot avoid: the grid's computed-torque batch
(one float loop per plant) and the grid's C closed loops (one plant integration per plant and tick),
each priced at the measured time of one float simulation of the move and hold in a batch of 8.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("design_dir")
    ap.add_argument("--runs", type=int, default=3)
    a = ap.parse_args()
    d = Path(a.design_dir)
    if not (d / "c" / "controller.json").is_file():
        sys.exit(f"bench_verify: no generated controller in {d / 'c'} (run 'invctl generate {d}' first)")
    walls = []
    for i in range(a.runs):
        t = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "codegen.cli", "verify", str(d), "--quiet"], cwd=ROOT,
                           capture_output=True, text=True)
        walls.append(time.perf_counter() - t)
        doc = json.loads((d / "verify.json").read_text())
        grid = doc.get("mismatch_summary") or {}
        print(f"run {i + 1}: exit {r.returncode}, {walls[-1]:.1f} s wall, verify {doc['seconds']:.1f} s, "
              f"mismatch grid ({grid.get('plants', 0)} plants) {grid.get('seconds', float('nan')):.1f} s", flush=True)
    from codegen.ctrlgen.commands import _fresh_controller
    from codegen.ctrlgen.plants import PlantSpec, grid as mismatch_plants
    from codegen.ctrlgen.verify_robust import computed_torque_peaks
    c, _ = _fresh_controller(str(d), None, lambda s: None)
    if c.structure != "robust":
        print("kernel-bound estimate: the robust structure's (this design is exact)")
        return
    t = time.perf_counter()
    computed_torque_peaks(c, [PlantSpec()] * 8)
    per_sim = (time.perf_counter() - t) / 8
    n = len(mismatch_plants())
    bound = 2 * n * per_sim
    print(f"kernel-bound: 2 x {n} plant simulations x {1e3 * per_sim:.0f} ms = {bound:.1f} s; "
          f"best run {min(walls):.1f} s (ratio {min(walls) / bound:.2f}; the rest is the build check, the "
          f"bit-exact and sanitizer runs, Python per tick and start-up)")


if __name__ == "__main__":
    main()
