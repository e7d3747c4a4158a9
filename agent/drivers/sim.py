"""The simulator driver: this robot's sensors and motors are the world server, over zenoh.

It subscribes to this robot's own sensor key only and publishes only its own command and
telemetry keys, so no robot can hear another robot (the paper's rule, kept by the transport).
The robot id and the controller configuration come from the world's claim queryable, so an
agent started anywhere with just an endpoint joins the run with the scenario's parameters.
"""

from __future__ import annotations

import os
import queue
import threading
import time
from typing import Any

from agent.driver import Assignment
from common import keys
from common.messages import Claim, Command, Observation, Telemetry, WireError, decode, encode
from common.scenario import ControllerConfig
from common.zenoh_config import ZenohSettings


class ClaimError(RuntimeError):
    """The world refused or never answered this agent's claim."""


class SimDriver:
    def __init__(
        self,
        settings: ZenohSettings,
        run_id: str,
        robot_id: int | None = None,
        claim_timeout_s: float = 30.0,
        latest_only: bool = False,
        stop: threading.Event | None = None,
    ) -> None:
        self._stop = stop  # set by SIGTERM/SIGINT: give up claiming at once, do not wait it out
        self._settings = settings
        self._run = keys.check_run_id(run_id)
        self._wanted = robot_id
        self._claim_timeout = claim_timeout_s
        self._latest_only = latest_only  # realtime: act on the newest reading, drop older ones
        self._inbox: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        self._rejected = 0
        self._session: Any = None
        self._entities: list[Any] = []
        self._cmd_pub: Any = None
        self._tel_pub: Any = None
        self.assignment: Assignment | None = None

    # -------------------------------------------------------------- lifecycle

    def open(self) -> Assignment:
        import zenoh  # opened here, after any fork, never at import

        self._session = zenoh.open(self._settings.to_config())
        claim = self._claim()
        controller = ControllerConfig.model_validate(claim.controller)
        rid = claim.robot
        s = self._session
        # Callbacks only enqueue bytes: no zenoh calls and no blocking inside them.
        self._entities.append(
            s.declare_subscriber(
                keys.sensors(self._run, rid),
                lambda sample: self._inbox.put(sample.payload.to_bytes()),
            )
        )
        reliable = {
            "congestion_control": zenoh.CongestionControl.BLOCK,
            "reliability": zenoh.Reliability.RELIABLE,
        }
        self._cmd_pub = s.declare_publisher(keys.cmd(self._run, rid), **reliable)
        self._tel_pub = s.declare_publisher(keys.telemetry(self._run, rid), **reliable)
        self._entities += [self._cmd_pub, self._tel_pub]
        # The token goes last: once the world sees it, our subscriber already exists.
        self._entities.append(s.liveliness().declare_token(keys.alive(self._run, rid)))
        self.assignment = Assignment(rid, claim.seed, claim.dt, controller)
        return self.assignment

    # The claim's stable identity: set before open(); None means this machine's host name.
    # The world gives a returning name back the id it held, when that id is free.
    name: str | None = None

    def _claim(self) -> Claim:
        import re
        import secrets
        import socket

        name = self.name or re.sub(r"[^A-Za-z0-9_.:-]", "_", socket.gethostname())[:64] or "agent"
        # nonce: this claim's own token, the same on every retry below (see WorldServer claims)
        params = f"pid={os.getpid()};name={name};nonce={secrets.token_hex(8)}"
        params += "" if self._wanted is None else f";id={self._wanted}"
        deadline = time.monotonic() + self._claim_timeout
        last_error = "no world server answered"
        while time.monotonic() < deadline:
            if self._stop is not None and self._stop.is_set():
                raise ClaimError("stopped before a robot id was claimed")
            for reply in self._session.get(f"{keys.world_claim(self._run)}?{params}", timeout=2.0):
                if reply.ok is not None:
                    try:
                        return decode(reply.ok.payload.to_bytes(), Claim)
                    except WireError as err:
                        last_error = f"the world's claim reply was malformed: {err}"
                else:
                    message = reply.err.payload.to_string()
                    raise ClaimError(f"the world refused the claim: {message}")
            time.sleep(0.2)
        raise ClaimError(
            f"could not claim a robot id in run {self._run!r} within "
            f"{self._claim_timeout:.0f} s: {last_error}"
        )

    def close(self) -> None:
        if self._session is None:
            return
        try:
            if self._cmd_pub is not None and self.assignment is not None:
                self._cmd_pub.put(encode(Command(self.assignment.robot_id, 0, 0.0, 0.0)))
            for entity in reversed(self._entities):
                entity.undeclare()
        finally:
            self._entities.clear()
            self._session.close()
            self._session = None

    # -------------------------------------------------------------- I/O

    def read(self, timeout: float) -> Observation | None:
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            try:
                payload = (
                    self._inbox.get(timeout=max(remaining, 0.0))
                    if remaining > 0
                    else self._inbox.get_nowait()
                )
            except queue.Empty:
                return None
            if self._latest_only:
                while True:
                    try:
                        payload = self._inbox.get_nowait()
                    except queue.Empty:
                        break
            try:
                return decode(payload, Observation)
            except WireError:
                self._rejected += 1

    def write(self, command: Command) -> None:
        self._cmd_pub.put(encode(command))

    def publish(self, telemetry: Telemetry) -> None:
        self._tel_pub.put(encode(telemetry))

    @property
    def rejected(self) -> int:
        return self._rejected
