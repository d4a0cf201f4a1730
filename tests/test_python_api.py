"""docs/python-api.md: its example runs as written and tracks."""

import contextlib
import io
import re
from pathlib import Path

DOC = Path(__file__).resolve().parent.parent / "docs" / "python-api.md"


def _example() -> str:
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)
    assert len(blocks) == 1, "the page has one runnable example (other blocks are ```text)"
    return blocks[0]


def test_the_documented_example_flies_and_tracks():
    ns: dict = {"__name__": "python_api_example"}
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(_example(), str(DOC), "exec"), ns)
    # its own Euler plant is not the controller's model: the observer takes it up
    assert ns["rmse_m"] < 0.002, (ns["rmse_m"], out.getvalue())  # measured 0.1 mm
    assert "helix RMSE" in out.getvalue()
    assert ns["cmd"].status == "ok"
    # the example flew no simbridge physics
    assert "simbridge.physics" not in _example()
