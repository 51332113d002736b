import os
import sys
from pathlib import Path

# Keep the numerical libraries to the cores CI has, and make src/ and tests/ importable.
os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
for path in (ROOT / "src", ROOT / "tests"):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))
