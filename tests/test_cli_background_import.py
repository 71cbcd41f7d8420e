"""``invctl design`` imports its report's matplotlib on a thread beside the design
(codegen.cli._import_in_background): the caller gets the module, or the import's own error, and
no thread is left behind (the report's figures fork only when this process has one thread)."""
from __future__ import annotations

import sys
import threading

import pytest

from codegen.cli import _import_in_background


def test_gives_the_module_and_leaves_no_thread():
    get = _import_in_background("codegen.report.design_report")
    mod = get()
    assert mod is sys.modules["codegen.report.design_report"] and callable(mod.write_design)
    assert not any(t.name.startswith("import ") for t in threading.enumerate())


def test_the_imports_error_reaches_the_caller():
    get = _import_in_background("codegen.no_such_module_here")
    with pytest.raises(ModuleNotFoundError, match="no_such_module_here"):
        get()
    assert not any(t.name.startswith("import ") for t in threading.enumerate())
