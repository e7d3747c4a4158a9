"""Binds an Episode to zenoh: the world server process (DESIGN sections 1 and 6).

Each tick it publishes every live robot's observation on that robot's own sensor key, then
(lockstep) waits for every live robot's command for that tick, with a bounded wait; a robot
still silent after ``lockstep_timeout_s`` gets zero velocity for that tick and is counted late.
Observations are re-sent every ``RESEND_S`` to robots that have not answered, and the agents
answer a repeated tick with the same command, so a lost message costs time, never correctness.

Zenoh callbacks only enqueue raw bytes; all decoding, counting and zenoh calls happen in this
loop. Anything malformed, spoofed (a command whose robot field is not the key's robot) or
unexpected is counted in ``rejected_messages`` and dropped.
"""

from __future__ import annotations

import os
import queue
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from common import keys
from common.messages import Claim, Command, Telemetry, WireError, WorldState, decode, encode
from common.zenoh_config import ZenohSettings
from worldserver.episode import Episode

RESEND_S = 0.5
STATE_EVERY_S = 1.0  # simulated seconds between world-state messages


class StartupError(RuntimeError):
    """Not enough robots showed up before tick 0."""


@dataclass
class _Robot:
    claimed_at: float
    pid: int | None = None
    present: bool = False
    name: str | None = None  # the claimant's stable identity (its host name by default)
    seen: bool = False  # its liveliness token has appeared since the claim
    nonce: str | None = None  # the claim's own token: the same claim retried gets the same id


@dataclass
class WorldServer:
    episode: Episode
    run_id: str
    settings: ZenohSettings
    stop_requested: Callable[[], bool] = lambda: False
    on_state: Callable[[WorldState], None] | None = None
    robots: dict[int, _Robot] = field(default_factory=dict)

    def __post_init__(self) -> None:
        keys.check_run_id(self.run_id)
        self._inbox: queue.SimpleQueue[tuple[str, str, Any]] = queue.SimpleQueue()
        self._session: Any = None
        self._entities: list[Any] = []
        self._sensor_pubs: dict[int, Any] = {}
        self._commands: dict[int, Command] = {}
        self.tick0_wall: float | None = None

    # ------------------------------------------------------------ lifecycle

    def open(self) -> None:
        import zenoh

        self._zenoh = zenoh
        s = self._session = zenoh.open(self.settings.to_config())
        put = self._inbox.put
        self._entities += [
            s.declare_subscriber(
                keys.all_cmds(self.run_id),
                lambda x: put(("cmd", str(x.key_expr), x.payload.to_bytes())),
            ),
            s.declare_subscriber(
                keys.all_telemetry(self.run_id),
                lambda x: put(("tel", str(x.key_expr), x.payload.to_bytes())),
            ),
            s.liveliness().declare_subscriber(
                keys.all_alive(self.run_id),
                lambda x: put(("alive", str(x.key_expr), x.kind == zenoh.SampleKind.PUT)),
                history=True,
            ),
        ]
        self._claims = s.declare_queryable(keys.world_claim(self.run_id))
        self._entities.append(self._claims)
        self._state_pub = s.declare_publisher(keys.world_state(self.run_id))
        self._entities.append(self._state_pub)
        reliable = {
            "congestion_control": zenoh.CongestionControl.BLOCK,
            "reliability": zenoh.Reliability.RELIABLE,
        }
        for rid in self.episode.world.robot_ids:
            self._sensor_pubs[rid] = s.declare_publisher(keys.sensors(self.run_id, rid), **reliable)
        self._entities += list(self._sensor_pubs.values())

    def close(self) -> None:
        if self._session is None:
            return
        for e in reversed(self._entities):
            try:
                e.undeclare()
            except Exception:
                pass
        self._session.close()
        self._session = None

    # ------------------------------------------------------------ claims and presence

    CLAIM_HOLD_S = 10.0  # an id claimed but whose token has not appeared yet stays held this long

    def _serve_claims(self) -> None:
        """Answer id claims (parameters ``pid``; optional ``id``, ``name``, ``nonce``).

        ``name`` is the agent's stable identity (its host name unless given): the world
        remembers which ids each name held, so an agent that restarts gets its old id back
        when that id is free. ``nonce`` is one claim's own token: an agent that retries
        because a reply was late gets the id it was already given, not a second one.
        """
        for r in self.robots.values():
            r.seen = r.seen or r.present
        while (query := self._claims.try_recv()) is not None:
            params = query.parameters
            pid = params.get("pid")
            wanted = params.get("id")
            name = params.get("name")
            nonce = params.get("nonce")
            try:
                for label, v in (("agent name", name), ("claim nonce", nonce)):
                    if v is not None and not (0 < len(v) <= 64 and v.isprintable()):
                        raise ValueError(f"{label} {v!r} must be 1-64 printable characters")
                rid = self._assign(int(wanted) if wanted is not None else None, name, nonce)
            except ValueError as err:
                query.reply_err(str(err).encode())
                continue
            ipid = int(pid) if pid and pid.isdigit() else None
            self.robots[rid] = _Robot(time.monotonic(), ipid, name=name, nonce=nonce)
            sc = self.episode.scenario
            claim = Claim(rid, sc.seed, sc.dt_s, sc.controller.model_dump(mode="json"))
            query.reply(keys.world_claim(self.run_id), encode(claim))

    def _assign(self, wanted: int | None, name: str | None = None, nonce: str | None = None) -> int:
        """A free id: the asked-for one, else one this name held before, else a fresh one.

        Held: a live token, or a claim younger than CLAIM_HOLD_S whose token has not shown up
        yet. Fresh ids (no other name held them) go first, so a restarting agent's old id
        is still free when it comes back.
        """
        world = self.episode.world
        now = time.monotonic()
        if nonce is not None:  # the same claim again: its reply came too late
            for rid, r in self.robots.items():
                pending = not r.present and not r.seen and now - r.claimed_at < self.CLAIM_HOLD_S
                if pending and r.nonce == nonce and wanted in (None, rid):
                    return rid
        held = {
            rid
            for rid, r in self.robots.items()
            if r.present or (not r.seen and now - r.claimed_at < self.CLAIM_HOLD_S)
        }
        if wanted is not None:
            if wanted not in world.robot_ids:
                raise ValueError(
                    f"robot id {wanted} does not exist in this run (1..{len(world.robot_ids)})"
                )
            if wanted in held:
                raise ValueError(f"robot id {wanted} is already claimed by a live agent")
            if not world.alive[wanted]:
                raise ValueError(f"robot {wanted} is dead in this run")
            return wanted
        free = [rid for rid in world.robot_ids if rid not in held and world.alive[rid]]
        if not free:
            raise ValueError("every robot id of this run is taken")

        def owner(rid: int) -> str | None:
            r = self.robots.get(rid)
            return r.name if r is not None else None

        mine = [rid for rid in free if name is not None and owner(rid) == name]
        fresh = [rid for rid in free if owner(rid) is None]
        return (mine or fresh or free)[0]

    def _drain(self, timeout: float, tick: int | None) -> None:
        """Handle everything that arrived; wait up to timeout for the first item."""
        try:
            item = self._inbox.get(timeout=timeout) if timeout > 0 else self._inbox.get_nowait()
        except queue.Empty:
            return
        while True:
            self._handle(item, tick)
            try:
                item = self._inbox.get_nowait()
            except queue.Empty:
                return

    def _handle(self, item: tuple[str, str, Any], tick: int | None) -> None:
        kind, key, payload = item
        rid = keys.robot_id_of(key)
        ep = self.episode
        if rid is None or rid not in ep.world.robot_ids:
            ep.rejected_messages += 1
            return
        if kind == "alive":
            robot = self.robots.setdefault(rid, _Robot(time.monotonic()))
            if payload:
                robot.present = True
            else:
                robot.present = False
                if self.tick0_wall is not None:
                    ep.robot_died(rid, self._scheduled.pop(rid, None))
            return
        try:
            msg = decode(payload, Command if kind == "cmd" else Telemetry)
        except WireError:
            ep.rejected_messages += 1
            return
        if msg.robot != rid:  # a robot speaking on another robot's key
            ep.rejected_messages += 1
            return
        if isinstance(msg, Telemetry):
            ep.behaviour_sets[rid] = msg.behaviour_set
        elif tick is None or msg.tick == tick:
            self._commands[rid] = msg
        # a command for an older tick is a late duplicate: not an error, just ignored

    def present(self) -> set[int]:
        return {rid for rid, r in self.robots.items() if r.present}

    def wait_for_robots(
        self, expected: int, timeout_s: float, progress: Callable[[int], None] | None = None
    ) -> None:
        deadline = time.monotonic() + timeout_s
        while len(self.present()) < expected:
            if self.stop_requested():
                raise KeyboardInterrupt
            if time.monotonic() > deadline:
                raise StartupError(
                    f"only {len(self.present())} of {expected} robots arrived "
                    f"within {timeout_s:.0f} s"
                )
            self._serve_claims()
            self._drain(0.02, None)
            if progress:
                progress(len(self.present()))

    # ------------------------------------------------------------ the loop

    def _publish_state(self, finished: bool = False) -> None:
        ep = self.episode
        s = ep.latest
        state = WorldState(
            ep.world.tick,
            ep.world.t,
            tuple(ep.world.robot_states()),
            s.coverage_m2,
            s.connected_fraction,
            finished,
        )
        self._state_pub.put(encode(state))
        if self.on_state:
            self.on_state(state)

    def _kill_due(self) -> None:
        """--fail: SIGKILL the agent process, then (lockstep) wait until its token is gone."""
        for f in self.episode.due_failures():
            robot = self.robots.get(f.robot_id)
            self._scheduled[f.robot_id] = f.t
            if robot is None or robot.pid is None:
                self.episode.robot_died(f.robot_id, f.t)
                continue
            try:
                os.kill(robot.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            if self.episode.scenario.mode == "lockstep":
                deadline = time.monotonic() + self.episode.scenario.lockstep_timeout_s
                while self.episode.world.alive[f.robot_id] and time.monotonic() < deadline:
                    self._drain(0.05, None)
                self.episode.robot_died(f.robot_id, f.t)

    def run(self) -> None:
        """Lockstep or realtime until the episode finishes or a stop is requested."""
        self._scheduled: dict[int, float] = {}
        ep = self.episode
        sc = ep.scenario
        self.tick0_wall = time.monotonic()
        next_state_t = 0.0
        period = sc.dt_s / sc.realtime_factor
        next_tick_wall = time.monotonic()
        while not ep.finished() and not self.stop_requested():
            self._kill_due()
            world = ep.world
            obs = world.observations()
            payloads = {rid: encode(o) for rid, o in obs.items()}
            for rid, p in payloads.items():
                self._sensor_pubs[rid].put(p)
            if sc.mode == "lockstep":
                self._commands = {}
                self._collect(payloads, world.tick)
                commands = self._commands
            else:
                next_tick_wall += period
                while (left := next_tick_wall - time.monotonic()) > 0:
                    self._drain(left, None)
                commands = {rid: c for rid, c in self._commands.items() if world.alive[rid]}
            world.step(commands)
            ep.after_step()
            self._serve_claims()
            if world.t >= next_state_t:
                self._publish_state()
                next_state_t = world.t + STATE_EVERY_S - 1e-9
        self._publish_state(finished=True)

    def _collect(self, payloads: dict[int, bytes], tick: int) -> None:
        ep = self.episode
        deadline = time.monotonic() + ep.scenario.lockstep_timeout_s
        resend_at = time.monotonic() + RESEND_S
        while True:
            missing = [rid for rid in payloads if rid not in self._commands and ep.world.alive[rid]]
            if not missing:
                return
            now = time.monotonic()
            if now >= deadline:
                ep.late_commands += len(missing)
                return
            if now >= resend_at:
                for rid in missing:
                    self._sensor_pubs[rid].put(payloads[rid])
                resend_at = now + RESEND_S
            self._drain(min(deadline, resend_at) - now, tick)
