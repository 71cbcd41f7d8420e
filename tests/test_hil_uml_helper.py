"""firmware_c/uml/ivc_uml_helper.c releases its fd and buffer on every path (valgrind).

Audit: `insmod` leaked the buffer when the read came up short and the fd when fstat failed.
Every error path the helper can take without loading a module is driven here; valgrind must
report no definite leak and no fd left open at exit.
"""
from __future__ import annotations

import re
import shutil
import subprocess

import pytest

from codegen.common.resources import firmware_dir


@pytest.fixture(scope="module")
def helper(tmp_path_factory):
    if shutil.which("valgrind") is None:
        pytest.fail("valgrind missing: apt-get install -y valgrind (scripts/setup.sh installs it)")
    exe = tmp_path_factory.mktemp("uml_helper") / "ivc_uml_helper"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-g", "-O0",
                    str(firmware_dir("uml") / "ivc_uml_helper.c"), "-o", str(exe)], check=True)
    return exe


def _cases(tmp):
    d = tmp / "a_directory"          # open() succeeds, read() fails: the short-read path
    d.mkdir()
    empty = tmp / "empty.ko"
    empty.write_bytes(b"")
    return {"directory": str(d), "empty": str(empty), "missing": str(tmp / "missing.ko"),
            "proc_file": "/proc/self/status"}   # st_size 0 although readable


@pytest.mark.parametrize("case", ["directory", "empty", "missing", "proc_file"])
def test_no_leak_on_error_paths(helper, tmp_path, case):
    path = _cases(tmp_path)[case]
    r = subprocess.run(["valgrind", "--leak-check=full", "--errors-for-leak-kinds=definite,indirect",
                        "--error-exitcode=99", "--track-fds=yes", str(helper), "insmod", path],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 1, (r.returncode, r.stderr[-2000:])       # refused with a message, no leak
    assert "ivc_uml_helper:" in r.stderr and path in r.stderr
    m = re.search(r"FILE DESCRIPTORS: (\d+) open", r.stderr)
    assert m and int(m.group(1)) <= 3, r.stderr[-2000:]              # only stdin/stdout/stderr
    assert "definitely lost" not in r.stderr or "definitely lost: 0 bytes" in r.stderr
