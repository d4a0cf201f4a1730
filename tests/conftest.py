import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent  # first on sys.path: pyproject's pytest `pythonpath`
os.environ.setdefault("QUATMPC_CONFIGS", str(ROOT / "configs"))
import offboard  # noqa: E402,F401  (before numpy: one BLAS thread per process)
import tools.kernels  # noqa: E402,F401  (before numpy: the same kernels on every x86-64 machine)


@pytest.fixture(scope="session")
def paper_quad():
    from simbridge.model.vehicle import load_vehicle

    return load_vehicle("paper_quad")


@pytest.fixture(scope="module")
def circle(tmp_path_factory):
    """A 4 s circle (r = 0.5 m at 1 m altitude): the short lockstep flight of the link and
    ground-truth tests."""
    from offboard.missions import load_mission

    p = tmp_path_factory.mktemp("m") / "circle4.yaml"
    p.write_text(
        "name: circle4\nduration_s: 4.0\ntrajectory:\n  type: harmonic\n  ramp_in_s: 1.0\n"
        "  x: {terms: [{amplitude_m: 0.5, frequency_hz: 0.25, phase_deg: 90}]}\n"
        "  y: {terms: [{amplitude_m: 0.5, frequency_hz: 0.25, phase_deg: 0}]}\n"
        "  z: {offset_m: -1.0}\n"
    )
    return load_mission(str(p))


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


@pytest.fixture
def helix15(tmp_path) -> str:
    """The shipped helix cut to its first 15 s (of 42): the take-off and the settling at the
    start point come first and stay whole. For the tests whose claim does not need both
    turns (seeded determinism, the solver-failure fallback): a third of the flight."""
    p = tmp_path / "helix15.yaml"
    text = (ROOT / "configs" / "missions" / "helix.yaml").read_text()
    assert "duration_s: 42.0" in text, "configs/missions/helix.yaml: duration_s changed"
    p.write_text(text.replace("duration_s: 42.0", "duration_s: 15.0"))
    return str(p)


# ------------------------------------------------------------------ order for `pytest -n 2`
# `make test` runs the suite on two xdist workers (--dist loadgroup --no-loadscope-reorder):
# the work is handed out in collection order, so the longest tests are collected first and
# start at once instead of ending the run alone on one worker (durations measured with
# `pytest --durations=60`, docs/benchmarks.md "Test suite"). Only the order changes; a plain
# `pytest` runs them in the same order on one process.
SLOW_FIRST = (
    "tests/test_faults.py::test_short_soak_memory_and_solve_time_stay_flat",
    "tests/test_mavlink_flight.py::test_lockstep_over_udp_20_of_20_runs_are_identical",
    "tests/test_harsh_link.py::test_every_mission_in_both_modes_survives_the_harsh_link",
    "tests/test_link_flights.py::test_a_hand_started_lockstep_simbridge_flies_the_embedded",
    "tests/test_campaign.py",
    "tests/test_golden.py::test_golden_report_is_bit_identical",
    "tests/test_tlog.py",
    "tests/test_mavlink_flight.py::test_two_lockstep_runs_give_identical_reports",
    "tests/test_tracking.py::test_model_mismatch",
    "tests/test_tracking.py::test_latency_is_compensated",
    "tests/test_rate_control.py::test_in_memory_flight_models_the_loop",
    "tests/test_dashboard_tmux.py",
    "tests/test_mavlink_flight.py::test_flies_over_mavlink_as_well_as_in_process",
    "tests/test_tracking.py::test_helix_with_wind",
    "tests/test_impair.py::test_client_flies_through_an_impaired_link",
    "tests/test_mavlink_flight.py::test_two_missions_back_to_back",
    "tests/test_flood.py",
    "tests/test_wheel.py",
    "tests/test_harsh_link.py",
    "tests/test_faults.py",
    "tests/test_plots.py",
)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    def rank(item: pytest.Item) -> int:
        return next(
            (i for i, p in enumerate(SLOW_FIRST) if item.nodeid.startswith(p)), len(SLOW_FIRST)
        )

    items.sort(key=rank)  # stable: within a rank, the collection order


# ------------------------------------------------------------------ wall and CPU per test
# QUATMPC_TEST_CPU=DIR (docs/benchmarks.md "Test suite"): each worker appends one line per
# test to DIR/cpu-<worker>.tsv: node id, wall s, CPU s (user + sys of the worker and of the
# children it reaped: the client and simbridge processes a test ran). A test whose CPU is far
# below its wall time waits on a real-time vehicle; the others are CPU-bound flights.
_CPU_DIR = os.environ.get("QUATMPC_TEST_CPU")


def _cpu_s() -> float:
    import resource

    s = resource.getrusage(resource.RUSAGE_SELF)
    c = resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime


if _CPU_DIR:

    @pytest.hookimpl(wrapper=True)
    def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None):
        import time

        t0, c0 = time.monotonic(), _cpu_s()
        try:
            return (yield)
        finally:
            wall, cpu = time.monotonic() - t0, _cpu_s() - c0
            worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
            Path(_CPU_DIR).mkdir(parents=True, exist_ok=True)
            with open(Path(_CPU_DIR) / f"cpu-{worker}.tsv", "a") as f:
                f.write(f"{item.nodeid}\t{wall:.3f}\t{cpu:.3f}\n")
