"""Binds an Episode to zenoh: the world server process (DESIGN sections 1 and 6).

Each tick it publishes every live robot's observation on that robot's own sensor key, then
(lockstep) waits for every live robot's command for that tick, with a bounded wait; a robot
still silent after ``lockstep_timeout_s`` gets zero velocity for that tick and is counted late.
Observations are re-sent every ``RESEND_S`` to robots that have not answered, and the agents
answer a repeated tick with the same command, so a lost message costs time, never correctness.

Zenoh callbacks only enqueue raw bytes; all decoding, counting and zenoh calls happen in this
loop. Anything malformed, spoofed (a command whose robot field is not the key's robot) or
unexpected is counted in ``rejected_messages`` and dropped.

Robots come and go: a robot whose agent process dies (its liveliness token goes) is marked
dead; if it died on its own (not by ``--fail``) a restarted agent may claim it again and the
robot carries on from where it stopped, at the next tick boundary. ``--fail K@T`` is a hardware
failure inside the world (DESIGN section 3): at T robot K's body stops, its radio goes silent,
its commands are ignored, and a :class:`Control` ``failed`` on its own control key tells its
agent to exit; no pid from the wire is ever signalled (on another host it is another process).
A finished run sends every robot a ``finished`` Control, so agents end with the run.
``snapshot``/``restore`` and the ``checkpoint`` hook let a world killed mid-run be restarted
from its last checkpoint; the agents, which keep their tokens, claim their ids again from the
new world.
"""

from __future__ import annotations

import math
import os
import queue
import socket
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from common import keys
from common.messages import (
    Claim,
    Command,
    Control,
    Observation,
    Telemetry,
    WireError,
    WorldState,
    decode,
    encode,
)
from common.zenoh_config import ZenohSettings
from worldserver.episode import Episode
from worldserver.loop import run_ticks

RESEND_S = 0.5
STATE_EVERY_S = 1.0  # simulated seconds between world-state messages
END_WAIT_S = 5.0  # wall seconds a finished world waits for its agents' tokens to go


class StartupError(RuntimeError):
    """Not enough robots showed up before tick 0."""


@dataclass
class _Robot:
    claimed_at: float
    pid: int | None = None  # as the claimant reported it: meaningful on its host only, never used
    present: bool = False
    name: str | None = None  # the claimant's stable identity (its host name by default)
    seen: bool = False  # its liveliness token has appeared since the claim
    nonce: str | None = None  # the claim's own token: the same claim retried gets the same id
    zid: str | None = None  # the claimant's zenoh session: the same session again is the same agent
    host: str | None = None  # the claimant's host name, as it reported it

    @property
    def claimed(self) -> bool:
        """Someone claimed it from this world (else: only a token seen, e.g. after a restart)."""
        return any(v is not None for v in (self.pid, self.name, self.nonce, self.zid))


@dataclass
class WorldServer:
    episode: Episode
    run_id: str
    settings: ZenohSettings
    stop_requested: Callable[[], bool] = lambda: False
    on_state: Callable[[WorldState], None] | None = None
    robots: dict[int, _Robot] = field(default_factory=dict)
    # called at a tick boundary every checkpoint_every_s simulated seconds (0: never), at most
    # once per CHECKPOINT_MIN_WALL_S of wall time, so that a fast lockstep run is not all writing
    checkpoint: Callable[[], None] | None = None
    checkpoint_every_s: float = 0.0
    log: Callable[[str], None] = lambda message: None

    def __post_init__(self) -> None:
        keys.check_run_id(self.run_id)
        self._inbox: queue.SimpleQueue[tuple[str, str, Any]] = queue.SimpleQueue()
        self._session: Any = None
        self._entities: list[Any] = []
        self._sensor_pubs: dict[int, Any] = {}
        self._commands: dict[int, Command] = {}
        self._command_wall: dict[int, float] = {}  # realtime: when each robot's last one came
        self._answered: dict[int, int] = {}  # robot -> the last tick it sent a command for
        self._rejoining: dict[int, float] = {}  # crashed robot -> when a new agent claimed it
        self._ended: dict[int, Control] = {}  # robot -> the Control its agent must exit on
        self._ended_sent = 0.0  # when the pending Controls were last (re-)sent
        self.tick0_wall: float | None = None
        self._states: Any = None  # worldserver.observe.StateStream, made on the first state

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
        self._robot_claims = s.declare_queryable(keys.world_claims(self.run_id))
        self._entities += [self._claims, self._robot_claims]
        self._state_pub = s.declare_publisher(keys.world_state(self.run_id))
        self._entities.append(self._state_pub)
        reliable = {
            "congestion_control": zenoh.CongestionControl.BLOCK,
            "reliability": zenoh.Reliability.RELIABLE,
        }
        self._control_pubs: dict[int, Any] = {}
        for rid in self.episode.world.robot_ids:
            self._sensor_pubs[rid] = s.declare_publisher(keys.sensors(self.run_id, rid), **reliable)
            self._control_pubs[rid] = s.declare_publisher(
                keys.control(self.run_id, rid), **reliable
            )
        self._entities += [*self._sensor_pubs.values(), *self._control_pubs.values()]

    def declare_alive(self) -> Any:
        """The world's liveliness token (agents and the launcher wait on it); undeclare it."""
        return self._session.liveliness().declare_token(keys.world_alive(self.run_id))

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
    CHECKPOINT_MIN_WALL_S = 1.0

    def _serve_claims(self) -> None:
        """Answer id claims on both claim keys (see _claim); claims for a given id go first,
        so that an any-id claim arriving at the same moment does not take one of those ids."""
        for r in self.robots.values():
            r.seen = r.seen or r.present
        for queryable, per_robot in ((self._robot_claims, True), (self._claims, False)):
            while (query := queryable.try_recv()) is not None:
                self._claim(query, per_robot)

    def _claim(self, query: Any, per_robot: bool) -> None:
        """One claim: `world/claim/K` for robot K, or `world/claim` for any free id.

        Parameters ``pid``; optional ``name``, ``nonce``, ``zid``, ``host`` (and ``id`` on the
        any-id key, the old form). ``pid`` and ``host`` are only recorded (result.json's
        ``processes``): a pid names a process on the claimant's host, never signalled here.
        ``name`` is the agent's stable identity (its host name unless given): the world remembers
        which ids each name held, so an agent that restarts gets its old id back when that id is
        free. ``nonce`` is one claim's own token: an agent that retries because a reply was late
        gets the id it was already given, not a second one.
        ``zid`` is the agent's zenoh session: after a world restart the same session claims
        its id again although its token never went.
        """
        params = query.parameters
        pid, name, nonce, zid, host = (
            params.get(k) for k in ("pid", "name", "nonce", "zid", "host")
        )
        try:
            labelled = (("agent name", name), ("claim nonce", nonce), ("session id", zid))
            for label, v in (*labelled, ("host name", host)):
                if v is not None and not (0 < len(v) <= 64 and v.isprintable()):
                    raise ValueError(f"{label} {v!r} must be 1-64 printable characters")
            wanted = params.get("id")
            if per_robot:
                rid_of_key = keys.claim_robot_id_of(str(query.key_expr))
                if rid_of_key is None or wanted not in (None, str(rid_of_key)):
                    raise ValueError(f"{query.key_expr} is not a claim for one robot id")
                want: int | None = rid_of_key
            else:
                want = int(wanted) if wanted is not None else None
            rid = self._assign(want, name, nonce, zid)
        except ValueError as err:
            query.reply_err(str(err).encode())
            return
        now = time.monotonic()
        old = self.robots.get(rid)
        present = old is not None and old.present
        ipid = int(pid) if pid and pid.isascii() and pid.isdigit() and len(pid) < 12 else None
        self.robots[rid] = _Robot(
            now, ipid, present=present, name=name, seen=present, nonce=nonce, zid=zid, host=host
        )
        if not self.episode.world.alive[rid]:
            self._rejoining[rid] = now  # revived once its new token shows up
        self.log(f"robot {rid} claimed by pid {ipid} on {host} (name {name})")
        sc = self.episode.scenario
        claim = Claim(rid, sc.seed, sc.dt_s, sc.controller.model_dump(mode="json"))
        query.reply(query.key_expr, encode(claim))

    def _assign(
        self,
        wanted: int | None,
        name: str | None = None,
        nonce: str | None = None,
        zid: str | None = None,
    ) -> int:
        """A free id: the asked-for one, else one this name held before, else a fresh one.

        Held: a live token, or a claim younger than CLAIM_HOLD_S whose token has not shown up
        yet. Fresh ids (no other name held them) go first, so a restarting agent's old id
        is still free when it comes back. A held id is given again to the session that holds
        it, and to anyone when only a token no claim of this world accounts for holds it (a
        restarted world). A dead robot is given out only if it crashed (not `--fail`), to an
        agent asking for its id or bearing the name that held it.
        """
        ep = self.episode
        world = ep.world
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
            r = self.robots.get(wanted)
            again = r is not None and ((zid is not None and r.zid == zid) or not r.claimed)
            if wanted in held and not again:
                raise ValueError(f"robot id {wanted} is already claimed by a live agent")
            if not world.alive[wanted] and not ep.can_rejoin(wanted):
                raise ValueError(f"robot {wanted} was killed by --fail in this run: it stays dead")
            return wanted

        def owner(rid: int) -> str | None:
            r = self.robots.get(rid)
            return r.name if r is not None else None

        free = [
            rid
            for rid in world.robot_ids
            if rid not in held and (world.alive[rid] or ep.can_rejoin(rid))
        ]
        mine = [rid for rid in free if name is not None and owner(rid) == name]
        fresh = [rid for rid in free if owner(rid) is None and world.alive[rid]]
        alive = [rid for rid in free if world.alive[rid]]
        choice = mine or fresh or alive
        if not choice:
            raise ValueError("every robot id of this run is taken")
        return choice[0]

    def _revive_rejoined(self) -> None:
        """At a tick boundary: crashed robots claimed again whose new token is up carry on."""
        for rid, since in list(self._rejoining.items()):
            r = self.robots.get(rid)
            if r is not None and r.present:
                del self._rejoining[rid]
                if self.episode.can_rejoin(rid):
                    self.episode.robot_rejoined(rid)
                    self._answered.pop(rid, None)
                    t = self.episode.world.t
                    self.log(f"robot {rid} rejoined at t={t:.1f} s (pid {r.pid})")
            elif time.monotonic() - since > self.CLAIM_HOLD_S:
                del self._rejoining[rid]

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
                if self.tick0_wall is not None and ep.world.alive[rid]:
                    ep.robot_died(rid, None, self._answered_t(rid))
                    self.log(f"robot {rid} lost at t={ep.world.t:.1f} s")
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
            return
        if not ep.world.alive[rid]:  # a dead robot's motors do not listen
            return
        if msg.tick <= ep.world.tick:  # it answered that tick: alive then
            self._answered[rid] = max(self._answered.get(rid, -1), msg.tick)
        if tick is None:  # realtime: the latest command stands (a stale stop included)
            self._commands[rid] = msg
            self._command_wall[rid] = time.monotonic()
        elif msg.tick == tick:
            # lockstep: the robot's first answer for this tick; a later one for the same tick
            # is a repeat or its stale stop while the world waited, and must not replace it
            self._commands.setdefault(rid, msg)
        # a command for an older tick is a late duplicate: not an error, just ignored

    def _current_commands(self) -> dict[int, Command]:
        """Realtime: each live robot's latest command, unless its base has timed out.

        A robot base stops by itself when its brain has gone quiet for
        ``robot.command_timeout_s``: the agent's own stale stop cannot reach the base across a
        cut link, and without this a cut-off robot drove on at its last speed.
        """
        alive = self.episode.world.alive
        oldest = time.monotonic() - self.episode.scenario.robot.command_timeout_s
        return {
            rid: c
            for rid, c in self._commands.items()
            if alive[rid] and self._command_wall.get(rid, -math.inf) >= oldest
        }

    def _answered_t(self, rid: int) -> float | None:
        """Sim time of the last observation robot rid answered (None: none since it joined)."""
        tick = self._answered.get(rid)
        return None if tick is None else tick * self.episode.world.dt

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
        if self._states is None:
            from worldserver.observe import StateStream

            self._states = StateStream(self.episode.map)
        state = self._states.next(self.episode, finished)
        self._state_pub.put(encode(state))
        if self.on_state:
            self.on_state(state)

    def _fail_due(self) -> None:
        """--fail: the robot's hardware dies in the world now; its agent is told to exit."""
        ep = self.episode
        for f in ep.due_failures():
            self._rejoining.pop(f.robot_id, None)
            ep.robot_died(f.robot_id, f.t, self._answered_t(f.robot_id))
            self._ended[f.robot_id] = Control(f.robot_id, "failed", f.t)
            self._ended_sent = 0.0
            self.log(f"robot {f.robot_id} failed at t={f.t:.1f} s (--fail): its agent is told")
        self._send_ends()

    def _send_ends(self) -> None:
        """(Re-)send each pending Control every RESEND_S until that robot's token has gone."""
        now = time.monotonic()
        if not self._ended or now - self._ended_sent < RESEND_S:
            return
        self._ended_sent = now
        for rid, control in list(self._ended.items()):
            robot = self.robots.get(rid)
            if robot is None or not robot.present:
                if robot is None or robot.seen:  # its agent has gone (or never came)
                    del self._ended[rid]
                continue
            self._control_pubs[rid].put(encode(control))

    def announce_end(self, wait_s: float = END_WAIT_S) -> None:
        """The run has finished: tell every agent still here, and wait (bounded) until they go."""
        t = self.episode.world.t
        for rid in self.present():
            self._ended.setdefault(rid, Control(rid, "finished", t))
        self._ended_sent = 0.0
        deadline = time.monotonic() + wait_s
        while self._ended and time.monotonic() < deadline:
            self._send_ends()
            self._drain(0.05, None)
        if self._ended:
            self.log(f"robots {sorted(self._ended)} still up {wait_s:.0f} s after the end")

    def processes(self) -> list[dict[str, Any]]:
        """result.json's ``processes`` as this world knows them: each pid beside its host."""
        me = {"role": "world", "robot_id": None, "pid": os.getpid(), "host": socket.gethostname()}
        return [me] + [
            {"role": "agent", "robot_id": rid, "pid": r.pid, "host": r.host}
            for rid, r in sorted(self.robots.items())
        ]

    def _maybe_checkpoint(self, force: bool = False) -> None:
        if self.checkpoint is None or self.checkpoint_every_s <= 0:
            return
        now, t = time.monotonic(), self.episode.world.t
        due = t >= self._next_checkpoint_t and now >= self._next_checkpoint_wall
        if force or due:
            self.checkpoint()
            self._next_checkpoint_t = t + self.checkpoint_every_s - 1e-9
            self._next_checkpoint_wall = now + self.CHECKPOINT_MIN_WALL_S

    def run(self) -> None:
        """Lockstep or realtime until the episode finishes or a stop is requested."""
        ep = self.episode
        sc = ep.scenario
        self.tick0_wall = time.monotonic()
        next_state_t = ep.world.t
        self._next_checkpoint_t, self._next_checkpoint_wall = ep.world.t, 0.0
        period = sc.dt_s / sc.realtime_factor
        next_tick_wall = time.monotonic()

        def before() -> None:
            self._revive_rejoined()
            self._maybe_checkpoint()
            self._fail_due()

        def exchange(observations: Mapping[int, Observation]) -> dict[int, Command]:
            nonlocal next_tick_wall
            payloads: dict[int, bytes] = {}
            for rid, o in observations.items():  # each sent once encoded: robot 1
                payloads[rid] = p = encode(o)  # thinks while the world encodes robot 2's
                self._sensor_pubs[rid].put(p)
            if sc.mode == "lockstep":
                self._commands = {}
                self._collect(payloads, ep.world.tick)
                return self._commands
            next_tick_wall += period
            while (left := next_tick_wall - time.monotonic()) > 0:
                self._drain(left, None)
            return self._current_commands()

        def after() -> None:
            nonlocal next_state_t
            self._serve_claims()
            self._send_ends()
            if ep.world.t >= next_state_t:
                self._publish_state()
                next_state_t = ep.world.t + STATE_EVERY_S - 1e-9

        run_ticks(ep, exchange, before, after, self.stop_requested)
        if not ep.finished():  # stopped early: keep where it stopped, to resume from
            self._maybe_checkpoint(force=True)
        self._publish_state(finished=True)

    # ------------------------------------------------------------ checkpoints

    def snapshot(self) -> dict[str, Any]:
        """The run so far (the episode) and who claimed which robot, as JSON-safe data."""
        return {
            "episode": self.episode.snapshot(),
            "robots": {
                str(rid): {"pid": r.pid, "name": r.name, "zid": r.zid, "host": r.host}
                for rid, r in self.robots.items()
                if r.claimed
            },
            "answered": {str(rid): tick for rid, tick in self._answered.items()},
        }

    def restore(self, state: dict[str, Any]) -> None:
        """Continue a snapshot()'s run: its claimants may claim their ids again (same session)."""
        self.episode.restore(state["episode"])
        now = time.monotonic()
        for rid, r in state["robots"].items():
            self.robots[int(rid)] = _Robot(
                now, r["pid"], name=r["name"], seen=True, zid=r["zid"], host=r.get("host")
            )
        self._answered = {int(rid): int(tick) for rid, tick in state["answered"].items()}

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
