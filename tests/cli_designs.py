"""Designs from config text through the CLI, as a user runs them (shared by module fixtures)."""
from __future__ import annotations

from pathlib import Path

from codegen.cli import main


def design_from_config(tmp_path_factory, name: str, config: str) -> Path:
    """`invctl design --config NAME.toml` with `config` as the file's text; the design directory."""
    d = tmp_path_factory.mktemp(name)
    cfg = d / f"{name}.toml"
    cfg.write_text(config)
    out = d / "design"
    assert main(["design", "--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    return out
