"""Golden-file comparison: generated text against tests/golden/, rewritten with ``pytest --update-golden``."""
from __future__ import annotations

import difflib
from pathlib import Path

GOLDEN = Path(__file__).resolve().parent / "golden"


def check_golden(case: str, files: dict[str, str], update: bool) -> None:
    """Every file of ``files`` equals tests/golden/CASE/NAME; with ``update`` the folder is rewritten."""
    d = GOLDEN / case
    if update:
        d.mkdir(parents=True, exist_ok=True)
        for old in d.iterdir():
            if old.name not in files:
                old.unlink()
        for name, text in files.items():
            (d / name).write_text(text)
        return
    assert d.is_dir(), f"no golden files for {case}: run pytest --update-golden and commit tests/golden/{case}"
    have = sorted(p.name for p in d.iterdir())
    assert have == sorted(files), f"golden {case}: files {have}, generated {sorted(files)}"
    for name, text in files.items():
        want = (d / name).read_text()
        if want != text:
            diff = "".join(difflib.unified_diff(want.splitlines(True), text.splitlines(True),
                                                f"golden/{case}/{name}", "generated", n=2))
            raise AssertionError(f"generated {name} differs from tests/golden/{case}/{name} (if intended: "
                                 f"pytest --update-golden, review, commit):\n{diff[:4000]}")
