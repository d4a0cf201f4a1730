"""tools.field_table: the issue-12 table built from campaign rows (no flights)."""

import math

import pytest

from tools.campaign import read_csv, write_csv
from tools.field_table import family, field_rows, main, render_markdown, targets


def row(mission, plant, controller, control, rmse, seed=0, completed=True):
    return {
        "mission": mission,
        "plant": plant,
        "controller": controller,
        "control": control,
        "disturbance": "none",
        "seed": seed,
        "completed": completed,
        "rmse_m.norm": rmse,
    }


def test_family_names_the_controller_without_its_mode():
    assert family("tracking@rates") == "tracking"
    assert family("tracking@motors+matched") == "matched"
    assert family("geometric@motors") == "geometric"
    assert family("px4pos") == "px4pos"


@pytest.fixture
def rows():
    return [
        # tracking: seeds 0-2, median 2 mm; the matched model 0.5 mm
        *(
            row("helix", "nodrag", "tracking@motors", "motors", r, s)
            for s, r in enumerate((1e-3, 2e-3, 9e-3))
        ),
        row("helix", "nodrag", "tracking@motors+matched", "motors", 0.5e-3),
        row("helix", "nodrag", "geometric@motors", "motors", 1.5e-3),
        row("helix", "nodrag", "px4pos", "position", 40e-3),
        row("helix", "nominal", "tracking@motors", "motors", 0.1e-3),
        row("helix", "nominal", "tracking@motors+matched", "motors", 0.1e-3),
        row("helix", "nominal", "geometric@motors", "motors", 1e-3),
        row("helix", "issue5", "tracking@motors", "motors", 0.25e-3),
        row("helix", "issue5", "tracking@motors", "motors", 7e-3, seed=1, completed=False),
    ]


def test_a_cell_is_the_median_of_the_completed_seeds(rows):
    frs = {(f.mission, f.plant, f.control): f for f in field_rows(rows)}
    nd = frs[("helix", "nodrag", "motors")]
    assert nd.rmse_m["tracking"] == pytest.approx(2e-3)
    assert nd.spread["tracking"] == pytest.approx((9e-3 - 1e-3) / 2e-3)
    assert nd.ratio() == pytest.approx(4.0)
    assert nd.best() == "geometric"  # matched is not the field
    assert nd.beats("geometric") is False and nd.beats("px4pos") is True
    i5 = frs[("helix", "issue5", "motors")]
    assert i5.runs["tracking"] == 2 and i5.completed["tracking"] == 1
    assert i5.rmse_m["tracking"] == pytest.approx(0.25e-3)  # the aborted run is not in it


def test_px4pos_stands_in_both_modes(rows):
    frs = field_rows(rows + [row("helix", "nodrag", "tracking@rates", "rates", 1e-3)])
    rates = [f for f in frs if f.control == "rates"]
    assert len(rates) == 1 and rates[0].rmse_m["px4pos"] == pytest.approx(40e-3)
    assert rates[0].beats("px4pos") is True
    assert math.isnan(rates[0].ratio())  # no matched flight in rates
    only = field_rows([row("helix", "nodrag", "px4pos", "position", 40e-3)])
    assert [(f.control, f.rmse_m["px4pos"]) for f in only] == [("position", 40e-3)]


def test_the_targets_count_what_failed(rows):
    t = targets(field_rows(rows), rows)
    assert t["every run completed"] == (len(rows) - 1, len(rows))
    assert t["every tracking run completed"] == (5, 6)  # the issue5 seed 1 aborted
    assert t["tracking <= 2x matched"] == (1, 2)  # nominal 1.0x met, nodrag 4x not
    assert t["tracking < geometric"] == (1, 2)
    assert t["tracking < px4pos"] == (1, 1)
    assert t["issue5 <= 3x nominal"] == (1, 1)  # 0.25 against 0.1 mm


def test_the_markdown_and_the_cli_agree(rows, tmp_path, capsys):
    write_csv(rows, tmp_path / "a.csv")
    assert main([str(tmp_path / "a.csv"), "--markdown", str(tmp_path / "t.md")]) == 0
    md = (tmp_path / "t.md").read_text()
    assert md == render_markdown(field_rows(back := read_csv(tmp_path / "a.csv")), back)
    assert "| helix | nodrag | motors | 2 | 1.5 | 40 | 0.5 | 4.0x | geometric |" in md
    assert "tracking <= 2x matched: 1 of 2" in capsys.readouterr().out


def test_a_file_that_is_not_a_campaign_csv_is_a_one_line_error(tmp_path, capsys):
    (tmp_path / "x.csv").write_text("a,b\n1,2\n")
    assert main([str(tmp_path / "x.csv")]) == 2
    assert "lacks the column" in capsys.readouterr().err
    assert main([str(tmp_path / "missing.csv")]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_a_variant_can_play_tracking(rows):
    rows = rows + [row("helix", "nodrag", "tracking_stage@motors", "motors", 1e-3)]
    plain = {(f.plant): f for f in field_rows(rows)}["nodrag"]
    assert plain.rmse_m["tracking_stage"] == pytest.approx(1e-3)
    assert plain.best() == "geometric"  # a variant is not the field
    as_t = {(f.plant): f for f in field_rows(rows, tracking="tracking_stage")}["nodrag"]
    assert as_t.rmse_m["tracking"] == pytest.approx(1e-3)
    assert as_t.rmse_m["tracking (shipped)"] == pytest.approx(2e-3)
    assert as_t.best() == "tracking" and as_t.ratio() == pytest.approx(2.0)
    # only the rows the variant flew count: nodrag, not nominal
    assert targets(field_rows(rows, "tracking_stage"), rows)["tracking < geometric"] == (1, 1)


def test_a_controller_that_never_completed_is_beaten():
    rows = [
        row("loop", "nominal", "tracking@motors", "motors", 3e-3),
        row("loop", "nominal", "px4pos", "position", 5.0, completed=False),
    ]
    (f,) = field_rows(rows)
    assert math.isnan(f.rmse_m["px4pos"]) and f.beats("px4pos") is True
    assert targets([f], rows)["tracking < px4pos"] == (1, 1)
