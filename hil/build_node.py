"""Build the controller node executable (firmware_c + generated bus code + a controller).

The controller is passed in as sources and include dirs, so the integrator can build against
the generated controller exactly as the tests build against tests/fixtures/stub_ctrl.
"""
from __future__ import annotations

import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from codegen.common.cache import cache_dir, cached_file, content_key
from codegen.common.cbuild import STRICT_CFLAGS, compile_objects, compiler_version
from codegen.common.cbuild import BuildError as CBuildError
from codegen.common.resources import firmware_dir

from .codegen_bus import write_bus_sources
from .protocol import BusProtocol

CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2",
          # SocketCAN/select/clock_gettime are POSIX + Linux, not ISO C99
          "-D_DEFAULT_SOURCE", "-D_POSIX_C_SOURCE=200809L")
NODE_SOURCES = ("ivc_e2e.c", "ivc_node.c", "ivc_can_linux.c", "ivc_clock_linux.c", "ivc_node_main_linux.c")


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
    """Generate the bus code for `proto` into out_dir/bus and compile the node executable.

    With gcc the controller's sources are compiled as verify's builds compile them (STRICT_CFLAGS,
    through cbuild's object cache): the node links the object the bit-exact checks ran, and the exact
    law's 10 s compile is not repeated; the node's own POSIX sources take CFLAGS. The executable is
    cached under the hash of what the build reads (flags, compiler, every source and every header of
    the include dirs, by name and text), so each HIL run of the same controller reuses it."""
    if shutil.which(cc) is None:
        raise BuildError(f"C compiler {cc!r} not found (Debian: apt-get install gcc, or clang for the fuzz build)")
    out = Path(out_dir)
    bus_dir = out / "bus"
    write_bus_sources(proto, bus_dir)
    fw = firmware_dir("node")
    exe = out / name
    includes = [bus_dir, fw, *[Path(d) for d in ctrl_include_dirs]]
    node_sources = [bus_dir / "ivc_bus.c", *[fw / s for s in NODE_SOURCES]]
    ctrl = [Path(s) for s in ctrl_sources]
    flags = [*CFLAGS, *extra_cflags]
    shared = cc == "gcc" and not extra_cflags
    # shared: the controller's objects (out/*.o, compiled below) stand in for its sources
    ctrl_inputs = [out / (p.stem + ".o") for p in ctrl] if shared else ctrl
    cmd = [cc, *flags, *[f"-I{d}" for d in includes], *map(str, node_sources), *map(str, ctrl_inputs), "-o", str(exe)]
    key = content_key([*flags, *STRICT_CFLAGS, str(shared), compiler_version(cc),
                       *(f"{p.name}\0{p.read_text()}" for p in [*node_sources, *ctrl]),
                       *(f"{i}\0{hdr.name}\0{hdr.read_text()}" for i, d in enumerate(includes) for hdr in sorted(d.glob("*.h")))])

    def compile_node(tmp: Path) -> None:
        if shared:
            try:
                compile_objects(ctrl, out, STRICT_CFLAGS, ctrl_include_dirs)
            except CBuildError as e:
                raise BuildError(f"node build: the controller does not compile:\n{e}") from e
        r = subprocess.run([*cmd[:-1], str(tmp)], capture_output=True, text=True)
        if r.returncode != 0:
            raise BuildError(f"node build failed ({' '.join(cmd)}):\n{r.stderr}")

    shutil.copy2(cached_file(cache_dir() / "node" / f"{name}_{key}", compile_node), exe)
    return NodeBuild(exe, bus_dir, cmd)
