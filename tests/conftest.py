import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
os.environ.setdefault("QUATMPC_CONFIGS", str(ROOT / "configs"))
import offboard  # noqa: E402,F401  (before numpy: one BLAS thread per process)


@pytest.fixture(scope="session")
def paper_quad():
    from simbridge.vehicle import load_vehicle

    return load_vehicle("paper_quad")
