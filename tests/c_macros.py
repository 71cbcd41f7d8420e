"""Integer #define values of generated C headers (the limits and formats the tests check against)."""
from __future__ import annotations

import re


def c_macros(text: str) -> dict[str, int]:
    """``#define IVC_NAME 123`` (optionally ``123u``) lines of a header's text, by name."""
    return {m.group(1): int(m.group(2)) for m in re.finditer(r"#define (IVC_\w+) (-?\d+)u?\b", text)}
