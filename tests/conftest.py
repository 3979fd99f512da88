import os
import tempfile
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")
# Tests never write the user's cache (~/.cache/reach): unless the caller chose a cache folder, they
# share one under the system's temporary folder (kept between runs so that TTL analyses are reused).
os.environ.setdefault("REACH_CACHE_DIR", str(Path(tempfile.gettempdir()) / f"reach-test-cache-{os.getuid()}"))
