import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
# Keep test builds inside the work tree unless the caller chose a cache.
os.environ.setdefault("INVCTL_CACHE_DIR", str(ROOT / ".invctl_cache" / "cffi"))
