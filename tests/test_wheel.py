"""A real package: build the sdist and the wheel (``python -m build``, the wheel from the sdist),
install the wheel into a fresh venv outside the repo, and fly a shipped mission with its
console scripts from a folder outside the repo, with no PYTHONPATH and no $QUATMPC_CONFIGS: in
process, over MAVLink against the installed ``simbridge`` script, and with the embedded
simbridge (the two MAVLink flights with the ``paper`` controller, which is the faster in
lockstep). The mission is the shipped ``loop`` (4.8 s, the shortest; was the 42 s helix):
what these tests claim is that the installed package finds its configs and its console
scripts fly a whole flight, not how well (the golden set holds the loop's figures; the helix
is still the mission the config test looks up by name).

No network and no reinstall of numpy & co.: the build uses this environment's setuptools
(``--no-isolation``), pip installs the wheel alone (``--no-deps --no-index``), and the venv
reaches this environment's dependencies through a ``.pth`` line naming its site-packages
(a plain path: the ``.pth`` files in there, e.g. an editable quatmpc, are not run, so the
import of ``simbridge`` can only find the wheel's).
"""

from __future__ import annotations

import json
import os
import shutil
import site
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

from simbridge.spawn import spawn

ROOT = Path(__file__).resolve().parent.parent
# one worker builds and installs the wheel once (the module's `installed` fixture, read by
# every test here; make test: pytest -n 2 --dist loadgroup; it was built on both workers)
pytestmark = pytest.mark.xdist_group("wheel")
# not part of a source tree (build output, caches, local venvs)
IGNORE = shutil.ignore_patterns(
    ".git",
    ".venv",
    "venv",
    "build",
    "dist",
    "*.egg-info",
    "__pycache__",
    ".pytest_cache",
    ".hypothesis",
    ".ruff_cache",
    "out",
    "*.tlog",
)


# the shortest shipped mission (configs/missions/loop.yaml): a whole flight, take-off to
# disarm, in 7-8 s of vehicle time
MISSION = "loop"


class Installed:
    def __init__(self, venv: Path, wheel: Path, sdist: Path, run_dir: Path):
        self.venv, self.wheel, self.sdist, self.run_dir = venv, wheel, sdist, run_dir
        self.bin = venv / "bin"
        self.env = {
            k: v
            for k, v in os.environ.items()
            if k not in ("PYTHONPATH", "QUATMPC_CONFIGS", "QUATMPC_SIGNING_KEY", "VIRTUAL_ENV")
        }

    def run(self, script: str, *args: str, timeout: float = 180) -> subprocess.CompletedProcess:
        return subprocess.run(
            [str(self.bin / script), *args],
            cwd=self.run_dir,
            env=self.env,
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
        )

    def fly(self, *args: str, timeout: float = 180) -> dict:
        out = self.run_dir / f"report-{len(list(self.run_dir.glob('report-*')))}.json"
        p = self.run(
            "offboard-mpc",
            "--mission",
            MISSION,
            "--quiet",
            "--report-json",
            str(out),
            *args,
            timeout=timeout,
        )
        assert p.returncode == 0, p.stderr
        return json.loads(out.read_text())


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Installed:
    tmp = tmp_path_factory.mktemp("wheel")
    assert ROOT not in tmp.parents
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=IGNORE)
    dist = tmp / "dist"
    p = subprocess.run(
        [sys.executable, "-m", "build", "--no-isolation", "--outdir", str(dist), str(src)],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    (wheel,), (sdist,) = dist.glob("quatmpc-*.whl"), dist.glob("quatmpc-*.tar.gz")

    venv = tmp / "venv"
    subprocess.run(
        [sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=60
    )
    vpy = venv / "bin" / "python"
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            str(vpy),
            "install",
            "-q",
            "--no-deps",
            "--no-index",
            str(wheel),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert p.returncode == 0, p.stderr
    purelib = subprocess.run(
        [str(vpy), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    deps = [d for d in site.getsitepackages() if Path(d).is_dir()]
    (Path(purelib) / "_quatmpc_test_deps.pth").write_text("".join(f"{d}\n" for d in deps))
    run_dir = tmp / "elsewhere"
    run_dir.mkdir()
    return Installed(venv, wheel, sdist, run_dir)


def test_wheel_holds_every_subpackage_and_the_shipped_configs(installed):
    names = set(zipfile.ZipFile(installed.wheel).namelist())
    for pkg in (
        "offboard",
        "offboard/controllers",
        "simbridge",
        "simbridge/model",
        "simbridge/protocol",
    ):
        assert f"{pkg}/__init__.py" in names, pkg
    configs = sorted(
        p.relative_to(ROOT / "configs").as_posix() for p in (ROOT / "configs").rglob("*.yaml")
    )
    assert configs and {f"simbridge/configs/{c}" for c in configs} <= names
    assert not any(n.startswith(("tests/", "tools/")) for n in names)
    sdist = set(tarfile.open(installed.sdist).getnames())
    top = next(iter(sdist)).split("/")[0]
    assert {f"{top}/setup.py", f"{top}/pyproject.toml"} <= sdist
    assert {f"{top}/configs/{c}" for c in configs} <= sdist


def test_installed_package_imports_itself_and_finds_its_configs(installed):
    p = subprocess.run(
        [
            str(installed.bin / "python"),
            "-c",
            "import offboard.controllers, simbridge; from simbridge.model.config import "
            "config_root, available; print(simbridge.__file__); print(config_root()); "
            "print(','.join(available('missions')))",
        ],
        cwd=installed.run_dir,
        env=installed.env,
        capture_output=True,
        text=True,
        check=False,
    )
    assert p.returncode == 0, p.stderr
    module, root, missions = p.stdout.split()
    assert Path(module).is_relative_to(installed.venv) and Path(root).is_relative_to(installed.venv)
    assert Path(root).name == "configs" and "helix" in missions.split(",")


def test_installed_offboard_mpc_flies_a_shipped_mission_in_process(installed):
    r = installed.fly("--sim", "inprocess")
    assert r["mission"] == MISSION and r["transport"] == "inprocess" and r["completed"] is True


def test_installed_console_scripts_fly_a_shipped_mission_over_mavlink(installed):
    """The installed ``simbridge`` script in lockstep (as fast as the two go, and not at the
    mercy of a busy machine's scheduling), flown by the installed ``offboard-mpc --connect``."""
    with spawn(
        lockstep=True,
        command=[str(installed.bin / "simbridge")],
        env=installed.env,
        cwd=installed.run_dir,
    ) as sim:
        r = installed.fly("--connect", sim.connect_url, "--controller", "paper", timeout=240)
        rc, summary = sim.stop()
    assert rc == 0 and "stopped at" in summary, summary
    assert r["transport"] == "mavlink" and r["embedded_sim"] is False
    assert r["completed"] is True and r["vehicle_landed_disarmed"] is True


def test_installed_offboard_mpc_flies_a_shipped_mission_with_its_embedded_simbridge(installed):
    r = installed.fly("--sim", "embedded", "--controller", "paper")
    assert r["transport"] == "mavlink" and r["embedded_sim"] is True and r["completed"] is True
