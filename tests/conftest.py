import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent  # first on sys.path: pyproject's pytest `pythonpath`
os.environ.setdefault("QUATMPC_CONFIGS", str(ROOT / "configs"))
import offboard  # noqa: E402,F401  (before numpy: one BLAS thread per process)


@pytest.fixture(scope="session")
def paper_quad():
    from simbridge.model.vehicle import load_vehicle

    return load_vehicle("paper_quad")


@pytest.fixture
def hover_mission(tmp_path):
    """A 3 s hover at 1.5 m: the short mission of the real-process flight tests."""
    p = tmp_path / "hover3.yaml"
    p.write_text(
        "name: hover3\nduration_s: 3.0\ntrajectory:\n  type: steps\n"
        "  start_ned_m: [0.0, 0.0, -1.5]\n"
        "  steps: []\n"
    )
    return str(p)
