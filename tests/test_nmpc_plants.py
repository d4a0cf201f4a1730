"""``nmpc`` on a plant that is not its model (issue 12, third round; docs/plants.md).

On the rotor-drag plant (a drag force the model does not have, turning with the velocity)
circle_fast is where the field is closest: nmpc@motors 24.5 mm against geometric's 30.3 mm in
the third-round campaign. Both are flown here as the campaign flies them (``run_one``).
"""

from __future__ import annotations

import pytest

from tools import campaign


def _rmse(controller: str, plant: str) -> float:
    r = campaign.run_one("circle_fast", controller, "none", 0, "paper_quad", plant)
    assert r["completed"], r.get("abort_reason")
    assert r["plant"] == plant and r["model"] == "vehicle"
    return r["rmse_m"]["norm"]


@pytest.mark.parametrize("control", ["motors", "rates"])
def test_nmpc_beats_geometric_on_circle_fast_under_rotor_drag(control):
    nmpc = _rmse(f"nmpc@{control}", "rotordrag")
    geometric = _rmse(f"geometric@{control}", "rotordrag")
    # campaign: motors 24.5 vs 30.3 mm, rates 23.1 vs 30.6 mm
    assert nmpc < 0.9 * geometric
    assert 0.020 < nmpc < 0.027
