"""The offboard-mpc command line: report JSON, error lines and exit codes."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def run(*args, **kw):
    return subprocess.run(
        [sys.executable, "-m", "offboard", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        **kw,
    )


def test_helix_report_json(tmp_path):
    out = tmp_path / "r.json"
    p = run(
        "--mission",
        "helix",
        "--sim",
        "inprocess",
        "--controller",
        "paper",
        "--seed",
        "0",
        "--report-json",
        str(out),
    )
    assert p.returncode == 0, p.stderr
    r = json.loads(out.read_text())
    assert r["mission"] == "helix" and r["completed"] is True and r["transport"] == "inprocess"
    assert "RMSE (m)" in p.stdout


def test_unknown_names_list_the_valid_ones():
    for flag, valid in (
        ("--mission", "helix"),
        ("--controller", "paper"),
        ("--disturbance", "wind"),
        ("--vehicle", "paper_quad"),
    ):
        p = run(flag, "nonesuch", "--quiet")
        assert p.returncode == 2
        line = p.stderr.strip()
        assert "\n" not in line and "nonesuch" in line and valid in line


def test_bad_yaml_value_names_file_and_key(tmp_path):
    bad = tmp_path / "badquad.yaml"
    text = (
        (ROOT / "configs/vehicles/paper_quad.yaml")
        .read_text()
        .replace("k_f_N_s2: 3.13e-5", "k_f_N_s2: -1")
    )
    bad.write_text(text)
    p = run("--vehicle", str(bad), "--quiet")
    assert p.returncode == 2
    assert p.stderr.strip() == "offboard-mpc: error: badquad.yaml: motor.k_f_N_s2: must be > 0"


def test_invalid_yaml_is_one_line(tmp_path):
    bad = tmp_path / "broken.yaml"
    bad.write_text("name: [unclosed\n")
    p = run("--mission", str(bad), "--quiet")
    assert p.returncode == 2
    assert p.stderr.strip().startswith("offboard-mpc: error: broken.yaml: invalid YAML")


def test_step_mission_stepping_one_axis_prints_its_table(tmp_path):
    m = tmp_path / "ystep.yaml"
    m.write_text(
        "name: ystep\nduration_s: 4.0\ntrajectory:\n  type: steps\n"
        "  start_ned_m: [0.0, 0.0, -1.0]\n"
        "  steps:\n    - {time_s: 0.5, axis: y, delta_m: 0.5}\n"
    )
    p = run("--mission", str(m), "--sim", "inprocess", "--control", "motors")
    assert p.returncode == 0, p.stderr
    row = next(ln for ln in p.stdout.splitlines() if "settling time" in ln)
    cells = [c.strip() for c in row.split("│") if c.strip()]
    assert cells[1] == "-" and cells[3] == "-" and float(cells[2]) > 0, row  # only y stepped
