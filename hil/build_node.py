"""Build the controller node executable (firmware_c + generated bus code + a controller).

The controller is passed in as sources and include dirs, so the integrator can build against
the generated controller exactly as the tests build against tests/fixtures/stub_ctrl.
"""
from __future__ import annotations

import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from codegen.common.resources import firmware_dir

from .codegen_bus import write_bus_sources
from .protocol import BusProtocol

CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2",
          # SocketCAN/select/clock_gettime are POSIX + Linux, not ISO C99
          "-D_DEFAULT_SOURCE", "-D_POSIX_C_SOURCE=200809L")
NODE_SOURCES = ("ivc_e2e.c", "ivc_node.c", "ivc_can_linux.c", "ivc_node_main_linux.c")


class BuildError(RuntimeError):
    pass


@dataclass(frozen=True)
class NodeBuild:
    executable: Path
    bus_dir: Path      # generated ivc_bus.{h,c}
    command: list[str]


def build_node(proto: BusProtocol, ctrl_sources: Sequence[str | Path], ctrl_include_dirs: Sequence[str | Path],
               out_dir: str | Path, *, name: str = "ivc_node", cc: str = "gcc",
               extra_cflags: Sequence[str] = ()) -> NodeBuild:
    """Generate the bus code for `proto` into out_dir/bus and compile the node executable."""
    out = Path(out_dir)
    bus_dir = out / "bus"
    write_bus_sources(proto, bus_dir)
    fw = firmware_dir("node")
    exe = out / name
    cmd = [cc, *CFLAGS, *extra_cflags, f"-I{bus_dir}", f"-I{fw}",
           *[f"-I{Path(d)}" for d in ctrl_include_dirs],
           str(bus_dir / "ivc_bus.c"), *[str(fw / s) for s in NODE_SOURCES],
           *[str(Path(s)) for s in ctrl_sources], "-o", str(exe)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise BuildError(f"node build failed ({' '.join(cmd)}):\n{r.stderr}")
    return NodeBuild(exe, bus_dir, cmd)
