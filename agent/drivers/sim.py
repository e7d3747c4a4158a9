"""The simulator driver: this robot's sensors and motors are the world server, over zenoh.

It subscribes to this robot's own sensor key only and publishes only its own command and
telemetry keys, so no robot can hear another robot (the paper's rule, kept by the transport).
The robot id and the controller configuration come from the world's claim queryable, so an
agent started anywhere with just an endpoint joins the run with the scenario's parameters.

Receive path: the readings go into a zenoh FIFO channel (a ring of one with ``latest_only``)
and ``read()`` blocks in the caller's thread on its ``recv()``: no callback thread, no Python
queue, one hand-off less per tick. There is no recv timeout, so the runner keeps the
stale-reading stop in its own watchdog thread and calls ``interrupt()`` to end a blocked read.

The world ends this robot with a :class:`Control` on its own control key: ``failed`` (a
``--fail``: its hardware died in the world) or ``finished`` (the run is over). The driver then
sets ``ended``, sets the stop event and ends a blocked read, so the agent exits by itself.

The world may restart mid-run: a thread watches the world's liveliness token, and when the
token comes back after it went, claims this robot's id again from the new world (the session,
its subscriber and this robot's own token stay as they are, zenoh reconnects the link).
"""

from __future__ import annotations

import json
import os
import re
import secrets
import socket
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from agent.driver import Assignment
from common import keys
from common.messages import (
    Claim,
    Command,
    Control,
    Observation,
    Telemetry,
    WireError,
    decode,
    encode,
)
from common.scenario import ControllerConfig
from common.zenoh_config import ZenohSettings

SENSOR_QUEUE = 64  # readings buffered; lockstep has one outstanding (plus re-sends)
# Re-dial a lost world/router every 0.25-1 s (zenoh's default backs off to 4 s): a restarted
# world gets its robots back within about a second. Not applied over a --zenoh-config file.
RECONNECT = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}


ZENOH_TIMEOUT = "Timeout"  # the error reply zenoh itself gives a query nobody answered in time


FAILED_STATUS = 3  # `relayswarm agent`'s exit status when the world failed its robot (--fail)


def end_status(ended: Control | None) -> int:
    """The agent's exit status: FAILED_STATUS when a --fail killed its robot, else 0 (the run
    finished, or a stop). A container's restart policy ``on-failure`` would restart a dead
    robot's agent: docker-compose.yml's agents have none."""
    return FAILED_STATUS if ended is not None and ended.reason == "failed" else 0


class ClaimError(RuntimeError):
    """The world refused or never answered this agent's claim."""


def _stderr(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


class SimDriver:
    def __init__(
        self,
        settings: ZenohSettings,
        run_id: str,
        robot_id: int | None = None,
        claim_timeout_s: float = 30.0,
        latest_only: bool = False,
        stop: threading.Event | None = None,
        name: str | None = None,
    ) -> None:
        # The claim's stable identity; None means this machine's host name. The world gives a
        # returning name back the id it held, when that id is free.
        self.name = name
        self._stop = stop  # set by SIGTERM/SIGINT: give up claiming at once, do not wait it out
        self._settings = settings
        self._run = keys.check_run_id(run_id)
        self._wanted = robot_id
        self._claim_timeout = claim_timeout_s
        self._latest_only = latest_only  # realtime: act on the newest reading, drop older ones
        self._rejected = 0
        self._session: Any = None
        self._zid: str | None = None
        self._entities: list[Any] = []
        self._sensors: Any = None  # the subscriber; its handler is what read() blocks on
        self._handler: Any = None
        self._world_watch: Any = None
        self._watch_thread: threading.Thread | None = None
        self._lock = threading.Lock()  # interrupt() (another thread) against close()
        self._interrupted = threading.Event()
        self._closing = threading.Event()
        self._cmd_pub: Any = None
        self._tel_pub: Any = None
        self.assignment: Assignment | None = None
        self.ended: Control | None = None  # the world's last word to this robot, once it came
        self.world_losses = 0  # times the world's token went
        self.reclaims = 0  # ids claimed again from a world that came back
        self.log: Callable[[str], None] = _stderr

    # -------------------------------------------------------------- lifecycle

    def _config(self) -> Any:
        conf = self._settings.to_config()
        if self._settings.config_file is None and not any(
            k.startswith("connect/retry") for k in self._settings.extra
        ):
            conf.insert_json5("connect/retry", json.dumps(RECONNECT))
        return conf

    def open(self) -> Assignment:
        import zenoh  # opened here, after any fork, never at import

        self._zenoh = zenoh
        self._session = zenoh.open(self._config())
        self._zid = str(self._session.info.zid())
        claim = self._claim()
        controller = ControllerConfig.model_validate(claim.controller)
        rid = claim.robot
        s = self._session
        handler = (
            zenoh.handlers.RingChannel(1)
            if self._latest_only
            else zenoh.handlers.FifoChannel(SENSOR_QUEUE)
        )
        self._sensors = s.declare_subscriber(keys.sensors(self._run, rid), handler)
        self._handler = self._sensors.handler
        reliable = {
            "congestion_control": zenoh.CongestionControl.BLOCK,
            "reliability": zenoh.Reliability.RELIABLE,
        }
        self._cmd_pub = s.declare_publisher(keys.cmd(self._run, rid), **reliable)
        self._tel_pub = s.declare_publisher(keys.telemetry(self._run, rid), **reliable)
        control = s.declare_subscriber(keys.control(self._run, rid), self._on_control)
        self._entities += [self._cmd_pub, self._tel_pub, control]
        # The token goes last: once the world sees it, our subscriber already exists.
        self._entities.append(s.liveliness().declare_token(keys.alive(self._run, rid)))
        self.assignment = Assignment(rid, claim.seed, claim.dt, controller)
        self._wanted = rid  # from now on every claim is for this robot
        self._world_watch = s.liveliness().declare_subscriber(
            keys.world_alive(self._run), zenoh.handlers.FifoChannel(16), history=True
        )
        self._watch_thread = threading.Thread(
            target=self._watch_world, name="world-watch", daemon=True
        )
        self._watch_thread.start()
        return self.assignment

    def _claim(self) -> Claim:
        """Robot K's own claim key when the id is known, else the any-id key (insecure runs)."""
        name = self.name or re.sub(r"[^A-Za-z0-9_.:-]", "_", socket.gethostname())[:64] or "agent"
        # nonce: this claim's own token, the same on every retry below (see WorldServer claims);
        # zid: this session, which the world recognises when it claims the same id again
        host = re.sub(r"[^A-Za-z0-9_.:-]", "_", socket.gethostname())[:64] or "unknown"
        nonce = secrets.token_hex(8)
        params = f"pid={os.getpid()};host={host};name={name};nonce={nonce};zid={self._zid}"
        if self._wanted is None:
            key = keys.world_claim(self._run)
        else:
            key = keys.world_claim_robot(self._run, self._wanted)
        deadline = time.monotonic() + self._claim_timeout
        last_error = "no world server answered"
        while time.monotonic() < deadline:
            if (self._stop is not None and self._stop.is_set()) or self._closing.is_set():
                raise ClaimError("stopped before a robot id was claimed")
            for reply in self._session.get(f"{key}?{params}", timeout=2.0):
                if reply.ok is not None:
                    try:
                        claim = decode(reply.ok.payload.to_bytes(), Claim)
                    except WireError as err:
                        last_error = f"the world's claim reply was malformed: {err}"
                        continue
                    if self._wanted not in (None, claim.robot):
                        last_error = f"the world answered with robot {claim.robot}"
                        continue
                    return claim
                message = reply.err.payload.to_string()
                if message == ZENOH_TIMEOUT:  # zenoh's own reply: the world was busy, ask again
                    last_error = "the world did not answer in time"
                    continue
                raise ClaimError(f"the world refused the claim: {message}")
            time.sleep(0.2)
        raise ClaimError(
            f"could not claim a robot id in run {self._run!r} within "
            f"{self._claim_timeout:.0f} s: {last_error}"
        )

    def _on_control(self, sample: Any) -> None:
        """zenoh's callback thread: the world ends this robot; stop and end a blocked read."""
        try:
            control = decode(sample.payload.to_bytes(), Control)
        except WireError:
            self._rejected += 1
            return
        if self.assignment is None or control.robot != self.assignment.robot_id:
            self._rejected += 1
            return
        if self.ended is None:
            self.ended = control
            self.log(f"the world ended this robot at t={control.t:.1f} s: {control.reason}")
        if self._stop is not None:
            self._stop.set()
        # not from this callback: undeclaring a subscriber inside zenoh's own thread
        threading.Thread(target=self.interrupt, name="control-stop", daemon=True).start()

    def _watch_world(self) -> None:
        """Claim our id again each time the world's token returns after it went."""
        lost = False
        handler = self._world_watch.handler
        while not self._closing.is_set():
            try:
                sample = handler.recv()
            except self._zenoh.ZError:  # undeclared by close()
                return
            if sample.kind == self._zenoh.SampleKind.DELETE:
                if not lost:
                    self.world_losses += 1
                    self.log("the world went away: waiting for it (the robot stops)")
                lost = True
            elif lost:
                lost = False
                try:
                    claim = self._claim()
                except ClaimError as err:
                    self.log(f"the world came back but {err}")
                    continue
                except Exception as err:  # the session closing under us
                    if not self._closing.is_set():
                        self.log(f"claiming again failed: {type(err).__name__}: {err}")
                    continue
                self.reclaims += 1
                self.log(f"the world came back: robot {claim.robot} claimed again")

    def interrupt(self) -> None:
        """End a read() blocked in recv, from another thread (a prompt stop on SIGTERM)."""
        self._interrupted.set()
        with self._lock:
            if self._sensors is not None:
                self._sensors.undeclare()  # the handler's recv() then raises "closed"
                self._sensors = None

    def close(self) -> None:
        if self._session is None:
            return
        self._closing.set()
        try:
            if self._cmd_pub is not None and self.assignment is not None:
                self._cmd_pub.put(encode(Command(self.assignment.robot_id, 0, 0.0, 0.0)))
            with self._lock:
                for entity in reversed(self._entities):
                    entity.undeclare()
                if self._sensors is not None:
                    self._sensors.undeclare()
                    self._sensors = None
                if self._world_watch is not None:
                    self._world_watch.undeclare()
                    self._world_watch = None
        finally:
            self._entities.clear()
            if self._watch_thread is not None:
                self._watch_thread.join(timeout=5.0)
            self._session.close()
            self._session = None

    # -------------------------------------------------------------- I/O

    def _next_sample(self, deadline: float | None) -> Any:
        """The next sample; None once interrupted or (with a deadline) when it passes."""
        if self._interrupted.is_set():
            return None
        try:
            if deadline is None:
                return self._handler.recv()
            while (sample := self._handler.try_recv()) is None:
                if time.monotonic() >= deadline or self._interrupted.is_set():
                    return None
                time.sleep(0.001)
            return sample
        except self._zenoh.ZError:  # the subscriber was undeclared: interrupted
            return None

    def read(self, timeout: float | None = None) -> Observation | None:
        """The next reading. ``timeout=None``: block until one arrives or ``interrupt()``."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while (sample := self._next_sample(deadline)) is not None:
            try:
                return decode(sample.payload.to_bytes(), Observation)
            except WireError:
                self._rejected += 1
        return None

    def write(self, command: Command) -> None:
        self._cmd_pub.put(encode(command))

    def publish(self, telemetry: Telemetry) -> None:
        self._tel_pub.put(encode(telemetry))

    @property
    def rejected(self) -> int:
        return self._rejected
