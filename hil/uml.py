"""Run a workload next to a real vcan interface inside User-Mode Linux (for kernels without CAN).

The guest mounts the host's whole filesystem as its root (hostfs), so the workload sees the
same files, Python and build products.  A generated init script sets up the environment,
loads can, can-raw, can-dev, vcan, creates the interface, runs the workload and writes its
stdout, stderr and exit status to a host directory, then powers off.  See
/work/shared/notes/vcan-without-kernel-can.md and firmware_c/uml/ivc_uml_helper.c for the two
workarounds this needs on some hosts (seccomp FP-regset probe, init_module instead of kmod).
"""
from __future__ import annotations

import hashlib
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping, Sequence

from codegen.common.resources import firmware_dir

FIX_CMD = "apt-get install -y user-mode-linux kmod can-utils"
MODULES = ("net/can/can.ko", "net/can/can-raw.ko", "drivers/net/can/dev/can-dev.ko", "drivers/net/can/vcan.ko")
GUEST_PATH = "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"


class VcanUnavailable(RuntimeError):
    """No way to get a vcan interface; the message says what to install or change."""


class WorkloadTimeout(RuntimeError):
    pass


@dataclass
class RunResult:
    returncode: int
    stdout: str
    stderr: str
    path: str                    # "native vcan" or "User-Mode Linux"
    wall_s: float                # host wall time of the whole run
    boot_s: float | None = None  # UML: guest uptime when the workload started
    console: str = field(default="", repr=False)
    cpu: int | None = None       # UML: the host CPU the guest was pinned to (None: not pinned)

    def check(self) -> "RunResult":
        if self.returncode != 0:
            raise subprocess.CalledProcessError(self.returncode, "workload", self.stdout, self.stderr)
        return self


def _uml_binary() -> str:
    exe = shutil.which("linux.uml") or ("/usr/bin/linux.uml" if Path("/usr/bin/linux.uml").exists() else None)
    if not exe:
        raise VcanUnavailable(f"this kernel has no CAN and User-Mode Linux is not installed "
                              f"(no linux.uml on PATH); install it with: {FIX_CMD}")
    return exe


def _uml_version(exe: str) -> str:
    r = subprocess.run([exe, "--version"], capture_output=True, text=True, timeout=30)
    v = r.stdout.strip().splitlines()[0] if r.stdout.strip() else ""
    if not v:
        raise VcanUnavailable(f"'{exe} --version' gave no kernel version: {r.stderr.strip()}")
    return v


def modules_dir(version: str) -> Path:
    d = Path("/usr/lib/uml/modules") / version / "kernel"
    missing = [m for m in MODULES if not (d / m).is_file()]
    if missing:
        raise VcanUnavailable(f"UML kernel {version}: CAN modules missing under {d} ({', '.join(missing)}); "
                              f"reinstall with: {FIX_CMD}")
    return d


def _hil_tmp_dir() -> Path:
    """This user's directory for the HIL's helper builds and the guests' CPU claims."""
    d = Path(tempfile.gettempdir()) / f"invctl-hil-{os.getuid()}"
    d.mkdir(parents=True, exist_ok=True)
    return d


def _build_cached(src_name: str, out_stem: str, flags: Sequence[str]) -> Path:
    """Compile a firmware_c helper once per source version into a per-user cache dir."""
    src = firmware_dir("uml") / src_name
    digest = hashlib.sha256(src.read_bytes()).hexdigest()[:12]
    out = _hil_tmp_dir() / f"{out_stem}-{digest}"
    if not out.exists():
        cc = shutil.which("gcc") or shutil.which("cc")
        if not cc:
            raise VcanUnavailable("a C compiler (gcc) is needed to build the UML helpers: apt-get install -y gcc")
        tmp = out.with_name(out.name + ".tmp")
        r = subprocess.run([cc, "-O2", "-Wall", *flags, "-o", str(tmp), str(src)], capture_output=True, text=True)
        if r.returncode != 0:
            raise VcanUnavailable(f"building {src} failed:\n{r.stderr}")
        tmp.replace(out)
    return out


def helper_binary() -> Path:
    """Guest-side module loader (firmware_c/uml/ivc_uml_helper.c)."""
    return _build_cached("ivc_uml_helper.c", "ivc_uml_helper", [])


def fpfix_library() -> Path:
    """LD_PRELOAD shim for linux.uml on hosts with a large XSAVE area (firmware_c/uml/ivc_uml_fpfix.c)."""
    return _build_cached("ivc_uml_fpfix.c", "ivc_uml_fpfix.so", ["-shared", "-fPIC", "-ldl"])


CPU_ENV = "INVCTL_UML_CPU"


def _cpu_busy(cpus: set[int]) -> dict[int, int]:
    """Busy jiffies per CPU from /proc/stat (all but idle and iowait)."""
    busy: dict[int, int] = {}
    with open("/proc/stat") as f:
        for line in f:
            name, *vals = line.split()
            if name.startswith("cpu") and name[3:].isdigit() and int(name[3:]) in cpus:
                v = [int(x) for x in vals]
                busy[int(name[3:])] = sum(v) - v[3] - (v[4] if len(v) > 4 else 0)
    return busy


def cpu_preference(allowed: set[int], before: Mapping[int, int], after: Mapping[int, int]) -> list[int]:
    """``allowed`` from the fewest busy jiffies between two /proc/stat readings to the most; ties go
    to the highest number (CPU 0 takes more of the host's interrupts)."""
    return sorted(sorted(allowed, reverse=True), key=lambda c: after.get(c, 0) - before.get(c, 0))


def claim_cpu(order: Sequence[int]) -> tuple[int, Callable[[], None]]:
    """The first CPU of ``order`` no other guest of this user holds (an flock on a file per CPU, held
    until the returned release is called, or the process ends), and that release; when every CPU is
    held, the first of ``order``, shared, with nothing to release.  Two guests started within the
    busy-sampling window see the same idle CPU; the claim sends the second one to the next."""
    import fcntl
    for c in order:
        fd = os.open(_hil_tmp_dir() / f"uml-cpu{c}.lock", os.O_CREAT | os.O_RDWR, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        return c, lambda fd=fd: os.close(fd)   # closing the descriptor drops its lock
    return order[0], lambda: None


def guest_cpu(sample_s: float = 0.05) -> tuple[int | None, Callable[[], None]]:
    """The host CPU to pin the guest to (None: no pinning), and the function that releases its claim.

    UML runs its kernel and every guest process as separate host processes that hand the one
    virtual CPU to each other through ptrace; when the host scheduler spreads them over CPUs,
    every hand-over is a cross-CPU wake-up (an IPI, and in a VM a VM exit).  Pinned to one CPU
    the guest loses no parallelism (it is uniprocessor), and on the 2-core VM the realtime HIL's
    p99 latency went from 0.7-1.3 ms to 0.15-0.19 ms and lock-step from 1.2-1.3x to 3.1-3.4x
    real time (README, "invctl hil").  ``INVCTL_UML_CPU``: a CPU number, or ``off``; by default
    the least busy allowed CPU over ``sample_s`` that no other guest holds (:func:`claim_cpu`),
    so guests started side by side (the parallel tests) take different CPUs."""
    allowed = set(os.sched_getaffinity(0))
    want = os.environ.get(CPU_ENV, "").strip()
    if want.lower() == "off":
        return None, lambda: None
    if want:
        if not want.isdigit() or int(want) not in allowed:
            raise VcanUnavailable(f"{CPU_ENV}={want!r}: must be 'off' or one of this process's CPUs "
                                  f"{sorted(allowed)}")
        return int(want), lambda: None
    if len(allowed) == 1:
        return next(iter(allowed)), lambda: None
    try:
        before = _cpu_busy(allowed)
        time.sleep(sample_s)
        after = _cpu_busy(allowed)
        order = cpu_preference(allowed, before, after)
    except (OSError, ValueError, IndexError):
        order = sorted(allowed, reverse=True)
    try:
        return claim_cpu(order)
    except OSError:            # no writable temporary directory: pin without a claim
        return order[0], lambda: None


def spawn_pinned(cmd: Sequence[str], cpu: int | None, **popen_kw) -> tuple[subprocess.Popen, int | None]:
    """``(subprocess.Popen(cmd, **popen_kw), cpu)`` with the child (and all it forks) on host CPU ``cpu``;
    the CPU returned is None when the host refused the affinity (the child then runs unpinned).

    A child inherits the affinity of the thread that forks it, so this thread's is set for the
    fork only and restored (other threads and the caller keep theirs)."""
    if cpu is None:
        return subprocess.Popen(list(cmd), **popen_kw), None
    own = os.sched_getaffinity(0)
    try:
        os.sched_setaffinity(0, {cpu})
    except OSError:
        return subprocess.Popen(list(cmd), **popen_kw), None
    try:
        return subprocess.Popen(list(cmd), **popen_kw), cpu
    finally:
        os.sched_setaffinity(0, own)


def _init_script(run_dir: Path, argv: Sequence[str], cwd: str, env: Mapping[str, str], channel: str,
                 fd: bool, helper: Path, mods: Path, timeout: float) -> str:
    q = shlex.quote
    lines = ["#!/bin/sh", f"export PATH={GUEST_PATH}", f"R={q(str(run_dir))}",
             "mount -t proc proc /proc", "mount -t sysfs sys /sys",
             "mount -t tmpfs tmpfs /dev/shm 2>/dev/null",
             "ip link set lo up 2>/dev/null",
             "fail() { echo \"$1\" > $R/setup_error; echo 125 > $R/rc; halt -f -p; }"]
    for m in MODULES:
        lines.append(f"{q(str(helper))} insmod {q(str(mods / m))} 2>>$R/setup_log || fail 'loading {m} failed'")
    lines.append(f"ip link add dev {q(channel)} type vcan 2>>$R/setup_log || fail 'ip link add {channel} failed'")
    if fd:
        lines.append(f"ip link set {q(channel)} mtu 72 2>>$R/setup_log || fail 'mtu 72 on {channel} failed'")
    lines.append(f"ip link set up {q(channel)} 2>>$R/setup_log || fail 'ip link set up {channel} failed'")
    lines.append("cut -d' ' -f1 /proc/uptime > $R/boot_s")
    envs = " ".join(f"{q(k)}={q(v)}" for k, v in env.items())
    cmd = " ".join(q(a) for a in argv)
    # the guest starts with an empty environment: run the workload under env -i with exactly env
    lines.append(f"cd {q(cwd)} || fail 'cd {cwd} failed'")
    lines.append(f"timeout -k 2 {int(max(1, timeout))} env -i {envs} {cmd} > $R/stdout 2> $R/stderr < /dev/null")
    lines.append("echo $? > $R/rc")
    lines.append("sync")
    lines.append("halt -f -p")
    return "\n".join(lines) + "\n"


def run_in_uml(argv: Sequence[str], cwd: str | Path | None = None, env: Mapping[str, str] | None = None,
               timeout: float = 300.0, channel: str = "vcan0", fd: bool = True, mem: str = "1G") -> RunResult:
    """Boot UML with `channel` up and run argv in it; returns when the guest has powered off."""
    cpu, release = guest_cpu()   # first: a bad INVCTL_UML_CPU is refused before anything is written
    try:
        return _run_in_uml(argv, cwd, env, timeout, channel, fd, mem, cpu)
    finally:
        release()


def _run_in_uml(argv: Sequence[str], cwd: str | Path | None, env: Mapping[str, str] | None, timeout: float,
                channel: str, fd: bool, mem: str, cpu: int | None) -> RunResult:
    exe = _uml_binary()
    mods = modules_dir(_uml_version(exe))
    helper = helper_binary()
    cwd = str(Path(cwd or os.getcwd()).resolve())
    env = dict(env if env is not None else default_env())
    run_dir = Path(tempfile.mkdtemp(prefix="invctl-uml-"))
    init = run_dir / "init.sh"
    init.write_text(_init_script(run_dir, argv, cwd, env, channel, fd, helper, mods, timeout))
    init.chmod(0o755)
    umid = f"invctl-{os.getpid()}-{run_dir.name[-8:]}"
    cmd = [exe, f"mem={mem}", "rootfstype=hostfs", "rootflags=/", "rw", f"init={init}", f"umid={umid}",
           "con=null", "con0=fd:0,fd:1"]
    # The shim is harmless where not needed (it only acts when the kernel's XSAVE area is larger
    # than UML's buffer), so it is always used rather than guessing from CPU flags.
    uml_env = dict(os.environ, LD_PRELOAD=str(fpfix_library()))
    t0 = time.monotonic()
    with open(run_dir / "console.log", "wb") as con:
        # own process group: UML forks one host process per guest process; a timeout kills them all
        p, cpu = spawn_pinned(cmd, cpu, stdin=subprocess.DEVNULL, stdout=con, stderr=subprocess.STDOUT,
                              start_new_session=True, env=uml_env)
        try:
            p.wait(timeout=timeout + 30)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
            raise WorkloadTimeout(f"User-Mode Linux run of {argv} exceeded {timeout + 30:.0f} s; killed "
                                  f"(console: {run_dir / 'console.log'})")
        finally:
            shutil.rmtree(Path.home() / ".uml" / umid, ignore_errors=True)
    wall = time.monotonic() - t0
    console = (run_dir / "console.log").read_text(errors="replace")

    def rd(name: str) -> str:
        f = run_dir / name
        return f.read_text(errors="replace") if f.exists() else ""

    if (run_dir / "setup_error").exists():
        raise VcanUnavailable(f"UML guest setup failed: {rd('setup_error').strip()}\n{rd('setup_log')}")
    if not rd("rc").strip():
        tail = "\n".join(console.splitlines()[-25:])
        raise VcanUnavailable(f"User-Mode Linux did not run the workload (exit {p.returncode}); console tail:\n{tail}")
    rc = int(rd("rc").strip())
    if rc == 124:
        raise WorkloadTimeout(f"workload {argv} timed out after {timeout:.0f} s inside UML; stderr:\n{rd('stderr')}")
    boot = float(rd("boot_s").strip()) if rd("boot_s").strip() else None
    result = RunResult(rc, rd("stdout"), rd("stderr"), "User-Mode Linux", wall, boot, console, cpu)
    shutil.rmtree(run_dir, ignore_errors=True)
    return result


def default_env() -> dict[str, str]:
    """Environment for a guest workload: this Python first on PATH, the repo importable, and the
    host's build cache (``INVCTL_CACHE_DIR``, where set): the guest then loads what the host built
    instead of compiling it again, with a compiler whose every start traps to the host."""
    from codegen.common.resources import repo_root

    keep = ("HOME", "LANG", "LC_ALL", "VIRTUAL_ENV", "PYENV_ROOT", "PYENV_VERSION", "TMPDIR", "INVCTL_CACHE_DIR")
    env = {k: os.environ[k] for k in keep if k in os.environ}
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), GUEST_PATH, os.environ.get("PATH", "")])
    pp = [str(repo_root())] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else [])
    env["PYTHONPATH"] = os.pathsep.join(pp)
    env["PYTHONUNBUFFERED"] = "1"
    return env
