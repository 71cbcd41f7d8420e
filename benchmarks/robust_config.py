"""The robust-structure benchmarks' command line: ``--preset NAME`` or ``--config FILE.toml``."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def robust_config(prog: str, what: str):
    """Parse ``--preset``/``--config`` and return the config; exit naming ``what`` unless it is robust."""
    ap = argparse.ArgumentParser(prog=prog)
    ap.add_argument("--preset", default="neusser2022")
    ap.add_argument("--config", help="a config file instead of the preset")
    args = ap.parse_args()
    from codegen.design.config import ConfigError, load_config, load_preset
    try:
        cfg = load_config(args.config) if args.config else load_preset(args.preset)
    except ConfigError as e:
        sys.exit(f"{prog}: {e}")
    if cfg.control.structure != "robust":
        sys.exit(f"{prog}: {what} is the robust structure's (control.structure = \"robust\")")
    return cfg
