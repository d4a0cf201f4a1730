"""Thin asyncio UDP adapter: two PX4 SITL links around one ``VehicleCore``.

Per PX4 SITL (``ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink``) each link has its own
bound local port and sends to a default remote port on loopback until the first datagram
it receives fixes the partner address (``mavlink_receiver.cpp``). Datagrams from anyone are
processed; replies and streams go to the partner.

The adapter owns the clocks (the core has none):

* real time: the physics runs at 1 kHz scheduled on ``loop.time() * speed_factor``,
  catching up without drift; a step executed more than ``LATE_TOLERANCE_S`` of wall time
  after its scheduled instant counts as late (``stats.late_steps``);
* lockstep: simulated time advances one quantum per valid offboard setpoint (the core's
  ``lockstep_quantum``); with no setpoint for ``LOCKSTEP_IDLE_S`` of wall time, one of each
  enabled stream goes out once per wall second at the frozen time (``keepalive``); and a
  HEARTBEAT is sent whenever none went out for a wall second, so that clients which do not
  know about lockstep (heartbeat timeouts of 3 s) stay connected at any setpoint rate.

Impaired links (``simbridge.impair``, real time only): each link direction may have its own
``LinkImpairment``; datagrams the vehicle receives are offered to the receive model at the
simulated time they arrive and processed (partner learning included) when due, datagrams it
sends are offered at the simulated time they are produced and go out when due. Delays are in
simulated time, so they scale with the speed factor, as the vehicle's timeouts do. A "cut"
(``set_cut``; the CLI toggles it on SIGUSR1) drops everything the vehicle would receive,
datagrams already in flight included, until it is lifted.

MAVLink 2 signing (``signing_key``, see ``simbridge.protocol.signing``): each link signs what it
sends (link_id 0 on the GCS link, 1 on the API link) and refuses what is not authentic.
Then only a datagram with at least one authentic message teaches a link its partner
address: otherwise anyone who sends first would receive the vehicle's telemetry and ACKs.
"""

from __future__ import annotations

import asyncio
import socket
import time
from dataclasses import dataclass, field

from .core import API, GCS, LINK_NAMES, VehicleCore
from .endpoint import VehicleEndpoint
from .impair import (
    DIRECTION_NAMES,
    RX,
    TX,
    AckLoss,
    DeliveryQueue,
    ImpairSpec,
    ImpairStats,
    LinkImpairment,
    ack_rng,
    impair_rng,
)

LATE_TOLERANCE_S = 0.005
LOCKSTEP_IDLE_S = 0.5
TICK_S = 0.001
MAX_BATCH_STEPS = 20  # re-read the clock and serve the sockets at least this often
# a lockstep datagram's size: below the 1472 bytes of UDP payload in one Ethernet frame
MAX_DATAGRAM_BYTES = 1400
MAX_DRAIN = 64  # datagrams read from a socket per readiness, after asyncio's one
RX_MAX_BYTES = 65535


@dataclass
class Stats:
    steps: int = 0
    late_steps: int = 0
    max_lateness_s: float = 0.0
    rx_datagrams: list = field(default_factory=lambda: [0, 0])
    tx_datagrams: list = field(default_factory=lambda: [0, 0])
    tx_errors: int = 0

    @property
    def late_fraction(self) -> float:
        return self.late_steps / self.steps if self.steps else 0.0


def pack_datagrams(frames: list[bytes], limit: int = MAX_DATAGRAM_BYTES) -> list[bytes]:
    """Consecutive MAVLink frames joined into as few datagrams of at most ``limit`` bytes as
    their order allows (a frame is never split).

    In lockstep a setpoint's answer (the streams that came due in the quantum, then ODOMETRY)
    goes out as one datagram instead of one per message: one wake-up of the client per tick
    instead of 1.7 (docs/benchmarks.md "Link cost"). UDP keeps the datagram whole and every
    MAVLink parser reads a datagram as a byte stream of frames (pymavlink ``parse_buffer``,
    MAVSDK, mavlink-router and ArduPilot send several frames per datagram). PX4 itself
    sends one frame per datagram (``mavlink_main.cpp``: ``send_start`` / ``send_bytes`` /
    ``send_finish`` with a ``MAVLINK_MAX_PACKET_LEN`` buffer); real time and impaired links
    keep doing that here, so loss and duplication still act per message."""
    out: list[bytes] = []
    cur: list[bytes] = []
    size = 0
    for f in frames:
        if cur and size + len(f) > limit:
            out.append(b"".join(cur))
            cur, size = [], 0
        cur.append(f)
        size += len(f)
    if cur:
        out.append(b"".join(cur))
    return out


class _Endpoint(asyncio.DatagramProtocol):
    def __init__(self, bridge: UdpBridge, link: int, default_remote: tuple):
        self.bridge = bridge
        self.link = link
        self.remote = default_remote
        self.partner_learned = False
        self.transport: asyncio.DatagramTransport | None = None
        self.sock: socket.socket | None = None  # the transport's socket (ours: we made it)
        self.closed = asyncio.get_running_loop().create_future()

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        self.bridge.on_wire(self.link, data, addr)
        # asyncio reads one datagram per readiness of the socket, and the real-time loop
        # serves the sockets once per batch of steps: on a loaded machine, when the vehicle
        # runs behind, the client's setpoints queued up and were taken one per batch, each
        # later in vehicle time (a hung client's last setpoint arrived ~0.1 s after it
        # stopped). So read what is queued now, as PX4's receiver does (mavlink_receiver.cpp
        # reads its socket until empty on each poll), at most MAX_DRAIN (a flood still
        # interleaves with the physics).
        sock = self.sock
        for _ in range(MAX_DRAIN):
            if sock is None or self.transport is None or self.transport.is_closing():
                return
            try:
                data, addr = sock.recvfrom(RX_MAX_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self.error_received(exc)
                return
            self.bridge.on_wire(self.link, data, addr)

    def learn(self, addr) -> None:
        if not self.partner_learned:
            self.remote = addr[:2]
            self.partner_learned = True

    def error_received(self, exc) -> None:  # e.g. ICMP port unreachable before a client listens
        self.bridge.stats.tx_errors += 1

    def connection_lost(self, exc) -> None:
        if not self.closed.done():
            self.closed.set_result(None)


class UdpBridge:
    """Runs a core over two UDP links until ``stop()``."""

    def __init__(
        self,
        core: VehicleCore,
        *,
        bind_host: str = "127.0.0.1",
        gcs_local_port: int = 18570,
        gcs_remote_port: int = 14550,
        api_local_port: int = 14580,
        api_remote_port: int = 14540,
        remote_host: str | None = None,
        speed_factor: float = 1.0,
        lockstep: bool = False,
        impairments: tuple[ImpairSpec, ImpairSpec] | None = None,
        impair_seed: int = 0,
        ack_loss: float = 0.0,
        signing_key: bytes | None = None,
        signing_clock=None,
    ):
        """``impairments``: (vehicle-receive, vehicle-send) specs applied on both links, each
        link direction with its own generator derived from ``impair_seed``; ``ack_loss`` the
        fraction of COMMAND_ACKs lost (``AckLoss``, lockstep too)."""
        if not speed_factor > 0:
            raise ValueError("speed_factor must be > 0")
        specs = impairments or (ImpairSpec(), ImpairSpec())
        if lockstep and any(sp.active for sp in specs):
            raise ValueError("link impairments need real time: in lockstep every state must arrive")
        self.impair_specs = specs
        # models[link][direction]; None = that direction is clean (no draws, no queue)
        self.models = [
            [
                LinkImpairment(specs[d], impair_rng(impair_seed, link, d))
                if specs[d].active
                else None
                for d in (RX, TX)
            ]
            for link in (GCS, API)
        ]
        self.impaired = any(m is not None for pair in self.models for m in pair)
        self.ack_loss = (
            [AckLoss(ack_loss, ack_rng(impair_seed, link)) for link in (GCS, API)]
            if ack_loss > 0
            else None
        )
        self._rxq = DeliveryQueue()  # items (link, data, addr)
        self._txq = DeliveryQueue()  # items (link, data)
        self.cut = False
        self.cut_count = 0
        self.core = core
        self.bind_host = bind_host
        self.remote_host = remote_host or ("::1" if ":" in bind_host else "127.0.0.1")
        self.local_ports = [gcs_local_port, api_local_port]
        self.remote_ports = [gcs_remote_port, api_remote_port]
        self.speed_factor = float(speed_factor)
        self.lockstep = lockstep
        self.signing = signing_key is not None
        self.endpoint = VehicleEndpoint(
            core, lockstep=lockstep, signing_key=signing_key, signing_clock=signing_clock
        )
        self.endpoints: list[_Endpoint] = []
        self.stats = Stats()
        self._stop = asyncio.Event()
        self._last_setpoint_wall = -1e9
        self._last_keepalive_wall = -1e9
        self._last_heartbeat_wall = -1e9

    # ------------------------------------------------------------------ sockets
    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        family = socket.AF_INET6 if ":" in self.bind_host else socket.AF_INET
        for link in (GCS, API):

            def ep_factory(link=link):
                return _Endpoint(self, link, (self.remote_host, self.remote_ports[link]))

            sock = socket.socket(family, socket.SOCK_DGRAM)
            try:
                sock.bind((self.bind_host, self.local_ports[link]))
            except OSError:
                sock.close()
                raise
            _, ep = await loop.create_datagram_endpoint(ep_factory, sock=sock)
            ep.sock = sock
            self.endpoints.append(ep)
            self.local_ports[link] = ep.transport.get_extra_info("sockname")[1]

    def describe(self) -> str:
        mode = "lockstep" if self.lockstep else f"real time x{self.speed_factor:g}"
        parts = [
            f"{LINK_NAMES[link]} {self.bind_host}:{self.local_ports[link]} -> "
            f"{self.endpoints[link].remote[0]}:{self.endpoints[link].remote[1]}"
            for link in (GCS, API)
        ]
        text = f"sysid {self.core.sysid}, " + ", ".join(parts) + f", {mode}"
        text += ", signing on" if self.signing else ", signing off"
        for d in (RX, TX):
            sp = self.impair_specs[d]
            if sp.active:
                text += (
                    f", {DIRECTION_NAMES[d]} loss {sp.loss:g} latency {sp.latency_s * 1e3:g} ms "
                    f"jitter {sp.jitter_s * 1e3:g} ms duplicate {sp.duplicate:g} "
                    f"reorder {sp.reorder:g}"
                )
        return text

    # ------------------------------------------------------------------ impairments
    def impair_stats(self, direction: int) -> ImpairStats:
        """Both links' figures of one direction (``cut`` counts the receive side only)."""
        tot = ImpairStats()
        for link in (GCS, API):
            m = self.models[link][direction]
            if m is not None:
                for k in ("offered", "lost", "duplicated", "reordered"):
                    setattr(tot, k, getattr(tot, k) + getattr(m.stats, k))
        if direction == RX:
            tot.cut = self.cut_count
        return tot

    def set_cut(self, on: bool) -> None:
        """Total loss of what the vehicle receives, on both links, while ``on``."""
        self.cut = bool(on)

    def _now_s(self) -> float:
        return self.core.time_us * 1e-6

    def on_wire(self, link: int, data: bytes, addr) -> None:
        """A datagram arrived on a link's socket."""
        if self.cut:
            self.cut_count += 1
            return
        model = self.models[link][RX]
        if model is None:
            self._deliver(link, data, addr)
            return
        t = self._now_s()
        # the payload is opaque to the model: the sender's address travels with the datagram
        self._rxq.push([(td, (link, *p)) for td, p in model.submit(t, (data, addr))])
        self._flush(t)

    def _deliver(self, link: int, data: bytes, addr) -> None:
        self.on_datagram(link, data, addr)

    def _flush(self, t: float) -> None:
        """Release held datagrams that waited too long, then everything due by ``t``."""
        for link in (GCS, API):
            rx, tx = self.models[link]
            if rx is not None:
                self._rxq.push([(td, (link, *p)) for td, p in rx.release(t)])
            if tx is not None:
                self._txq.push([(td, (link, p)) for td, p in tx.release(t)])
        for link, data in self._txq.pop_due(t):
            self._sendto(link, data)
        for link, data, addr in self._rxq.pop_due(t):
            if self.cut:  # in flight when the link was cut: gone
                self.cut_count += 1
            else:
                self._deliver(link, data, addr)

    def _sendto(self, link: int, data: bytes) -> None:
        ep = self.endpoints[link]
        try:
            ep.transport.sendto(data, ep.remote)
            self.stats.tx_datagrams[link] += 1
        except OSError:
            self.stats.tx_errors += 1

    def _send(self, out: list) -> None:
        impaired = False
        batch: tuple[list, list] = ([], [])  # lockstep, per link: the frames of one datagram
        for link, msg in out:
            kind = msg.get_type()
            if kind == "HEARTBEAT" and link == GCS:
                self._last_heartbeat_wall = time.monotonic()
            if kind == "COMMAND_ACK" and self.ack_loss and self.ack_loss[link].drops():
                continue
            data = self.endpoint.encode(link, msg)
            model = self.models[link][TX]
            if model is not None:
                self._txq.push([(td, (link, d)) for td, d in model.submit(self._now_s(), data)])
                impaired = True
            elif self.lockstep:
                batch[link].append(data)
            else:
                self._sendto(link, data)
        for link in (GCS, API):
            for datagram in pack_datagrams(batch[link]):
                self._sendto(link, datagram)
        if impaired:
            self._flush(self._now_s())

    def on_datagram(self, link: int, data: bytes, addr=None) -> None:
        self.stats.rx_datagrams[link] += 1
        reply = self.endpoint.on_datagram(link, data)
        if addr is not None and (reply.decoded or not self.signing):
            self.endpoints[link].learn(addr)
        if reply.setpoint_accepted:
            self._last_setpoint_wall = time.monotonic()
        self._send(reply.out)

    # ------------------------------------------------------------------ running
    def stop(self) -> None:
        self._stop.set()

    async def run(self) -> None:
        if not self.endpoints:
            await self.open()
        try:
            if self.lockstep:
                await self._run_lockstep()
            else:
                await self._run_realtime()
        finally:
            for ep in self.endpoints:
                ep.transport.close()
            for ep in self.endpoints:
                await ep.closed

    async def _run_realtime(self) -> None:
        core = self.core
        k = self.speed_factor
        dt_us = core.dt_us
        loop = asyncio.get_running_loop()
        wall0 = loop.time()
        sim0 = core.time_us
        self._send(core.advance(0))
        while not self._stop.is_set():
            now = loop.time()
            target_us = sim0 + int((now - wall0) * k * 1e6)
            n = 0
            while core.time_us + dt_us <= target_us and n < MAX_BATCH_STEPS:
                sched = wall0 + (core.time_us + dt_us - sim0) / (k * 1e6)
                late = now - sched
                if late > LATE_TOLERANCE_S:
                    self.stats.late_steps += 1
                self.stats.max_lateness_s = max(self.stats.max_lateness_s, late)
                if self.impaired:  # what is due at this instant acts before the step
                    self._flush(self._now_s())
                self._send(core.advance(1))
                self.stats.steps += 1
                n += 1
            if n == MAX_BATCH_STEPS:
                await asyncio.sleep(0)  # behind: serve the sockets, then catch up
                continue
            next_sched = wall0 + (core.time_us + dt_us - sim0) / (k * 1e6)
            await asyncio.sleep(max(0.0, min(TICK_S, next_sched - loop.time())))

    async def _run_lockstep(self) -> None:
        core = self.core
        self._send(core.advance(0))
        self._send(core.keepalive())
        self._last_keepalive_wall = time.monotonic()
        while not self._stop.is_set():
            try:
                await asyncio.wait_for(self._stop.wait(), timeout=0.05)
            except TimeoutError:
                pass
            now = time.monotonic()
            idle = now - self._last_setpoint_wall >= LOCKSTEP_IDLE_S
            if idle and now - self._last_keepalive_wall >= 1.0:
                self._last_keepalive_wall = now
                self._send(core.keepalive())
            elif now - self._last_heartbeat_wall >= 1.0:
                self._send(core.heartbeat())
