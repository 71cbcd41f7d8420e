"""Build and run the libFuzzer harness of the node (firmware_c/node/ivc_node_fuzz.c).

The harness links the node logic, the generated bus code (CAN FD layout with int32 signals, as
``invctl hil`` uses) and the generated q31 controller of a design (DESIGN_DIR/c, from
``invctl generate``; either structure: the exact law's q/qd frame or the robust one's encoder
counts), compiled with clang ``-fsanitize=fuzzer,address,undefined``.

    python3 -m hil.fuzz DESIGN_DIR [--seconds N] [--out DIR] [--jobs J]

Exit status: 0 no finding within the time, 1 a finding (crash, sanitizer report or invariant
violation; the reproducer is in OUT/artifacts), 2 usage/build error.  ``make fuzz`` runs it long.
"""
from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from codegen.common.resources import firmware_dir
from codegen.ctrlgen.manifest import ManifestError, load_manifest

from .codegen_bus import write_bus_sources
from .protocol import build_protocol

CLANG_PACKAGES = "clang (Debian: apt-get install -y clang libclang-rt-14-dev)"
SANITIZERS = "-fsanitize=fuzzer,address,undefined"
FUZZ_SOURCES = ("ivc_node_fuzz.c", "ivc_node.c", "ivc_e2e.c")


class FuzzBuildError(RuntimeError):
    pass


@dataclass(frozen=True)
class FuzzBuild:
    executable: Path
    command: list[str]
    seed_offsets: int = 16      # bytes of the start-state offsets in a seed's sensor group (2 n or 2 joints)


def find_clang() -> str:
    for cc in ("clang", "clang-16", "clang-15", "clang-14"):
        path = shutil.which(cc)
        if path:
            return path
    raise FuzzBuildError(f"no clang found: install {CLANG_PACKAGES} (scripts/setup.sh does)")


def build_fuzzer(design_dir: str | Path, out_dir: str | Path, cc: str | None = None,
                 extra_cflags: tuple[str, ...] = ()) -> FuzzBuild:
    ci = load_manifest(Path(design_dir) / "c")
    if ci.structure == "robust":
        # the encoder-count frame of invctl hil (hil.harness builds the same)
        enc = next(f.count for f in ci.sensor_fields if f.name == "enc")
        proto = build_protocol(fd=True, sensor_bits=32, torque_shift=ci.torque_shift, encoders=enc)
    else:
        proto = build_protocol(fd=True, sensor_bits=32, q_shifts=list(ci.q_shifts), qd_shifts=list(ci.qd_shifts),
                               torque_shift=ci.torque_shift, n_modes=ci.n_modes)
    out = Path(out_dir)
    bus = out / "bus"
    write_bus_sources(proto, bus)
    write_seed_header(design_dir, ci, bus / "ivc_fuzz_seed.h")
    fw = firmware_dir("node")
    exe = out / "ivc_node_fuzz"
    obj = out / "obj"
    obj.mkdir(parents=True, exist_ok=True)
    cc = cc or find_clang()
    common = ["-std=c99", "-g", "-fsanitize=fuzzer-no-link,address,undefined", "-fno-sanitize-recover=undefined",
              "-fno-omit-frame-pointer", *extra_cflags, f"-I{bus}", f"-I{fw}", f"-I{ci.include_dir}"]
    # The generated law is one very large function: clang -O1 with the sanitizers needs minutes on
    # it, -O0 seconds.  The node, the bus code and the harness are optimised (-O1).
    units = [(bus / "ivc_bus.c", "-O1"), *[(fw / s, "-O1") for s in FUZZ_SOURCES],
             *[(s, "-O0") for s in ci.source_paths]]
    objects, commands = [], []
    for src, opt in units:
        o = obj / (src.stem + ".o")
        cmd = [cc, *common, opt, "-c", str(src), "-o", str(o)]
        commands.append(cmd)
        _run(cmd)
        objects.append(str(o))
    link = [cc, "-g", SANITIZERS, *objects, "-lm", "-o", str(exe)]
    commands.append(link)
    _run(link)
    return FuzzBuild(exe, link, 2 if ci.structure == "robust" else 2 * len(ci.q_shifts))


def _run(cmd: list[str]) -> None:
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        hint = ""
        if "libclang_rt" in r.stderr or "cannot find" in r.stderr or "unsupported option" in r.stderr:
            hint = f"\nthe libFuzzer/sanitizer runtime is missing: install {CLANG_PACKAGES}"
        raise FuzzBuildError(f"fuzzer build failed ({' '.join(cmd)}):\n{r.stderr[-4000:]}{hint}")


def write_seed_header(design_dir: str | Path, ci, path: Path) -> None:
    """The design's start state in the controller's raw sensor format: the harness perturbs it to
    reach the controller's working envelope (random int32 sensors only ever exercise FAULT)."""
    from codegen.ctrlgen.spec import load_spec
    spec = load_spec(Path(design_dir))
    if ci.structure == "robust":
        # encoder counts of the start pose's joint angles th = (phi1, phi2 - phi1)
        import numpy as np
        from codegen.ctrlgen.robust import joint_counts
        x0 = np.concatenate([spec.q_start, np.zeros_like(spec.q_start)])
        q0 = [int(v) for v in joint_counts(x0, spec.encoder_counts_per_rev)]
    else:
        q0 = [max(-2 ** 31 + 1, min(2 ** 31 - 2, int(round(float(v) * 2.0 ** s))))
              for v, s in zip(spec.q_start, ci.q_shifts)]
    path.write_text("/* Generated by hil/fuzz.py: the design's start state, controller raw format. */\n"
                    f"static const int32_t ivc_fuzz_q0[{len(q0)}] = {{{', '.join(map(str, q0))}}};\n")


def seed_inputs(offsets: int = 16) -> list[bytes]:
    """Start corpus: sync, plausible sensor groups, START, a move, a silence, ENABLE."""
    cfg = bytes([19, 9, 1])                                   # watchdog 20 ticks, status every 10, max_delta 2

    def group(k: int) -> bytes:
        return bytes([2, 0x20, 0]) + bytes(offsets)            # op 2, start state, nothing withheld, next tick
    ctrl = lambda c: bytes([3, c, 0])                              # noqa: E731
    step = lambda: bytes([4, 0xF4, 0x01, 0])                       # noqa: E731  (500 us)
    move = b"".join(group(k) + step() for k in range(40))
    silence = bytes([4, 0x10, 0x27, 1])                            # 10 s
    return [cfg + ctrl(0) + ctrl(0) + move,
            cfg + ctrl(0) + ctrl(0) + group(0) + ctrl(1) + move,
            cfg + ctrl(0) + ctrl(0) + group(0) + ctrl(1) + move + silence + ctrl(3) + move + ctrl(1) + move]


def run_fuzzer(fb: FuzzBuild, seconds: int, out_dir: str | Path, jobs: int = 1, seed: int | None = None) -> dict:
    out = Path(out_dir)
    corpus, artifacts = out / "corpus", out / "artifacts"
    corpus.mkdir(parents=True, exist_ok=True)
    artifacts.mkdir(parents=True, exist_ok=True)
    for i, seed_in in enumerate(seed_inputs(fb.seed_offsets)):
        (corpus / f"seed{i}").write_bytes(seed_in)
    args = [str(fb.executable), str(corpus), f"-max_total_time={seconds}", f"-artifact_prefix={artifacts}/",
            "-max_len=4096", "-print_final_stats=1"]
    if seed is not None:
        args.append(f"-seed={seed}")
    if jobs > 1:
        args += [f"-jobs={jobs}", f"-workers={jobs}"]
    r = subprocess.run(args, capture_output=True, text=True, timeout=seconds + 120)
    findings = sorted(str(p) for p in artifacts.iterdir())
    stats = {}
    for line in r.stderr.splitlines():
        if line.startswith("stat::"):
            k, _, v = line[len("stat::"):].partition(":")
            stats[k.strip()] = v.strip()
    violations = [ln for ln in r.stderr.splitlines() if "invariant violated" in ln or "runtime error:" in ln
                  or "ERROR: AddressSanitizer" in ln or "ERROR: libFuzzer" in ln]
    return {"rc": r.returncode, "findings": findings, "stats": stats, "violations": violations,
            "log_tail": r.stderr[-4000:]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("design_dir")
    ap.add_argument("--seconds", type=int, default=600)
    ap.add_argument("--out", default="build/fuzz")
    ap.add_argument("--jobs", type=int, default=1)
    a = ap.parse_args(argv)
    if a.seconds <= 0:
        print("hil.fuzz: --seconds must be positive", file=sys.stderr)
        return 2
    try:
        fb = build_fuzzer(a.design_dir, a.out)
    except (FuzzBuildError, ManifestError) as e:
        print(f"hil.fuzz: {e}", file=sys.stderr)
        return 2
    res = run_fuzzer(fb, a.seconds, a.out, a.jobs)
    print(f"hil.fuzz: {a.seconds} s, rc {res['rc']}, runs {res['stats'].get('number_of_executed_units', '?')}, "
          f"findings {res['findings'] or 'none'}")
    if res["rc"] != 0 or res["findings"]:
        print("\n".join(res["violations"]) or res["log_tail"], file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
