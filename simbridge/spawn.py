"""Start a simbridge vehicle as a child process: the one way tools, tests and the client do it.

``spawn(...)`` runs ``python -m simbridge`` (or a given command, e.g. an installed ``simbridge``
console script) on loopback, waits for its ``simbridge: ready:`` line on stderr and returns a
:class:`SimProcess` with the ports and ``stop()``; it is a context manager. The child binds its
own local ports (``--gcs-local-port 0 --api-local-port 0`` unless told otherwise) and *sends*
its API link to ``api_port``, which is where the offboard client listens
(``--connect udpin:127.0.0.1:<api_port>``, :attr:`SimProcess.connect_url`), as PX4 SITL does.

The signing key goes to the child through its environment (``$QUATMPC_SIGNING_KEY``), never
argv: ``ps`` shows argv to every user. Without ``signing_key`` the variable is removed, so a
spawned vehicle signs exactly when its caller says so.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType

from simbridge.protocol.signing import ENV_VAR as SIGNING_ENV_VAR

READY_PREFIX = "simbridge: ready:"  # simbridge/cli.py prints it once the UDP links are open
LOOPBACK = "127.0.0.1"
# the folder holding the simbridge package: a checkout's root, or site-packages
PACKAGE_ROOT = Path(__file__).resolve().parent.parent


class SpawnError(RuntimeError):
    """The child exited or stayed silent before its ready line; ``stderr`` is what it said."""

    def __init__(self, message: str, returncode: int | None, stderr: str):
        super().__init__(message)
        self.returncode, self.stderr = returncode, stderr


def free_udp_port(host: str = LOOPBACK) -> int:
    """A UDP port on ``host`` that nobody has bound (free at the moment of asking).

    There is a window between closing this socket and the child binding the port; on loopback
    with the kernel's ephemeral range it has not been hit in practice, and it is the price of
    telling a child its port on the command line."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def simbridge_command(*args: str) -> list[str]:
    """``python -m simbridge ARGS`` with this interpreter (for runs that are meant to fail
    before the ready line, e.g. CLI error tests; a vehicle to fly is :func:`spawn`'s)."""
    return [sys.executable, "-m", "simbridge", *args]


def child_env(
    base: Mapping[str, str] | None = None,
    *,
    signing_key: bytes | None = None,
    pythonpath: bool = True,
) -> dict[str, str]:
    """The environment of a simbridge child: ``base`` (default ``os.environ``), the signing key
    set or removed, and, with ``pythonpath``, this simbridge's folder first on ``PYTHONPATH`` so
    that the child imports the same code as its parent (a checkout that is not installed)."""
    env = dict(os.environ if base is None else base)
    env.pop(SIGNING_ENV_VAR, None)
    if signing_key is not None:
        env[SIGNING_ENV_VAR] = signing_key.hex()
    if pythonpath:
        rest = env.get("PYTHONPATH", "")
        env["PYTHONPATH"] = str(PACKAGE_ROOT) + (os.pathsep + rest if rest else "")
    return env


class SimProcess:
    """A running simbridge child. ``api_port``/``gcs_port`` are the loopback ports it sends its
    API and GCS links to; ``ready_line`` is its ready line, ``preamble`` any stderr before it
    (warnings)."""

    def __init__(
        self,
        proc: subprocess.Popen,
        *,
        api_port: int,
        gcs_port: int,
        ready_line: str,
        preamble: str = "",
    ):
        self.proc, self.api_port, self.gcs_port = proc, api_port, gcs_port
        self.ready_line, self.preamble = ready_line, preamble
        self._result: tuple[int, str] | None = None

    @property
    def connect_url(self) -> str:
        """What ``offboard-mpc --connect`` takes to fly this vehicle."""
        return f"udpin:{LOOPBACK}:{self.api_port}"

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, sig: int = signal.SIGINT, timeout_s: float = 10.0) -> tuple[int, str]:
        """Signal (SIGINT: simbridge prints its summary and exits 0), wait up to ``timeout_s``,
        kill if it did not stop; returns (exit code, stderr after the ready line). Idempotent."""
        if self._result is None:
            if self.proc.poll() is None:
                self.proc.send_signal(sig)
            try:
                rc = self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                rc = self.proc.wait()
            rest = ""
            if self.proc.stderr is not None:
                rest = self.proc.stderr.read()
                self.proc.stderr.close()
            self._result = (rc, rest)
        return self._result

    def kill(self) -> tuple[int, str]:
        """SIGKILL: the vehicle dies without a word (no summary line)."""
        return self.stop(signal.SIGKILL)

    def __enter__(self) -> SimProcess:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()


def spawn(
    *args: str,
    api_port: int | None = None,
    gcs_port: int | None = None,
    api_local_port: int = 0,
    gcs_local_port: int = 0,
    vehicle: str | None = None,
    disturbance: str | None = None,
    seed: int | None = None,
    lockstep: bool = False,
    speed_factor: float | None = None,
    signing_key: bytes | None = None,
    env: Mapping[str, str] | None = None,
    command: Sequence[str] | None = None,
    cwd: str | Path | None = None,
    stdout: int | None = subprocess.DEVNULL,
    ready_timeout_s: float = 30.0,
) -> SimProcess:
    """Start simbridge and wait for its ready line.

    ``api_port``/``gcs_port``: where the child sends its API/GCS links (default: a free port
    each; nobody needs to listen on the GCS one). ``args`` go to simbridge as they are, after
    the flags built from the keywords. ``command`` replaces ``python -m simbridge`` (an installed
    console script); then ``PYTHONPATH`` is left as ``env`` has it. Raises :class:`SpawnError`
    if the child exits or says nothing ready within ``ready_timeout_s``.
    """
    api_port = free_udp_port() if api_port is None else api_port
    gcs_port = free_udp_port() if gcs_port is None else gcs_port
    argv = [
        *(command or simbridge_command()),
        "--udp",
        str(gcs_port),
        "--api-udp",
        str(api_port),
        "--gcs-local-port",
        str(gcs_local_port),
        "--api-local-port",
        str(api_local_port),
    ]
    if vehicle is not None:
        argv += ["--vehicle", vehicle]
    if disturbance is not None:
        argv += ["--disturbance", disturbance]
    if seed is not None:
        argv += ["--seed", str(seed)]
    if lockstep:
        argv += ["--lockstep"]
    if speed_factor is not None:
        argv += ["--speed-factor", repr(float(speed_factor))]
    argv += list(args)
    proc = subprocess.Popen(
        argv,
        stdin=subprocess.DEVNULL,
        stdout=stdout,
        stderr=subprocess.PIPE,
        text=True,
        env=child_env(env, signing_key=signing_key, pythonpath=command is None),
        cwd=None if cwd is None else str(cwd),
    )
    ready, preamble = _wait_ready(proc, ready_timeout_s)
    return SimProcess(
        proc, api_port=api_port, gcs_port=gcs_port, ready_line=ready, preamble=preamble
    )


def _wait_ready(proc: subprocess.Popen, timeout_s: float) -> tuple[str, str]:
    """Read stderr lines until the ready line; a thread, so that a silent child times out
    instead of blocking ``readline`` forever. Returns (ready line, the lines before it)."""
    lines: list[str] = []
    done = threading.Event()

    def read() -> None:
        try:
            for line in proc.stderr:  # type: ignore[union-attr]
                lines.append(line)
                if line.startswith(READY_PREFIX):
                    return
        finally:
            done.set()

    reader = threading.Thread(target=read, name="simbridge-ready", daemon=True)
    reader.start()
    timed_out = not done.wait(timeout_s)
    if not timed_out and lines and lines[-1].startswith(READY_PREFIX):
        return lines[-1], "".join(lines[:-1])
    if timed_out:
        proc.kill()
    try:
        rc = proc.wait(10.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        rc = proc.wait()
    reader.join(5.0)
    said = "".join(lines).strip()
    if proc.stderr is not None:
        proc.stderr.close()
    why = f"no ready line within {timeout_s:g} s" if timed_out else f"exited with code {rc}"
    raise SpawnError(f"simbridge did not start ({why}): {said or '(no output)'}", rc, said)
