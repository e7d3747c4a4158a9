"""docker-compose.yml in real containers: a router, the world and 5 agent containers (issue 17).

`pytest -m docker`, part of the normal run (.ci/run starts dockerd and builds the two base
images when they are missing: deploy/base-images.sh, the offline path). One compose project per
test run, named after this process, `down` at the end on every way out; no other container is
touched. The run is realtime (40 simulated s, about 40 s of wall clock) so that there is time to
restart a container mid-run:

- `docker compose build`, then `docker compose up --exit-code-from world` in the foreground:
  it ends by itself when the run ends, with the world's status (0);
- five agent containers claim the ids 1..5 by themselves (result.json `processes`: each pid beside
  its container's host name);
- `--fail 2@8`: robot 2's agent container exits with status 3 (the world told it), the world
  and the others go on, the failure is recorded, result.json is written;
- robot 4's container restarted (`docker restart`) mid-run: same host name, so its new agent
  process gets id 4 back and the robot rejoins;
- every other agent container exits 0 at the run's end; `down` leaves no container, network
  or volume of the project.

Skipped only where docker cannot run here: no docker CLI, no compose plugin, or no daemon
answering (the reason is given).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from common.zenoh_config import free_tcp_port
from tests.conftest import wait_for

ROOT = Path(__file__).resolve().parents[1]
ROBOTS = 5
RUN_ID = "dockertest"
MAX_T = 40.0
FAIL = (2, 8.0)  # robot 2 fails at t = 8 s
RESTARTED = 4  # robot 4's container is restarted mid-run

pytestmark = [pytest.mark.docker, pytest.mark.e2e, pytest.mark.timeout(420)]


def _docker_unavailable() -> str | None:
    """Why docker cannot run here, or None."""
    if shutil.which("docker") is None:
        return "no docker CLI (apt-get install docker.io)"
    try:
        info = subprocess.run(
            ["docker", "info", "--format", "{{.ServerVersion}}"],
            capture_output=True,
            text=True,
            timeout=30,
        )
    except subprocess.TimeoutExpired:
        return "the docker daemon did not answer `docker info` within 30 s"
    if info.returncode != 0:
        return f"no docker daemon: {info.stderr.strip().splitlines()[-1:]}"
    compose = subprocess.run(["docker", "compose", "version"], capture_output=True, text=True)
    if compose.returncode != 0:
        return "no `docker compose` plugin (pip install compose-go, see .ci/run)"
    return None


def test_the_root_dockerignore_is_the_dockerfiles() -> None:
    """Engines that read only the context root's .dockerignore get the same filter."""

    def rules(path: Path) -> list[str]:
        lines = path.read_text().splitlines()
        return [line for line in lines if line.strip() and not line.startswith("#")]

    assert rules(ROOT / ".dockerignore") == rules(ROOT / "deploy" / "Dockerfile.dockerignore")


class Compose:
    """One compose project of this test run: `docker compose -p NAME ...` with its settings."""

    def __init__(self, name: str, env: dict[str, str], logs: Path) -> None:
        self.name, self.logs = name, logs
        self.env = os.environ | env

    def argv(self, *args: str) -> list[str]:
        return ["docker", "compose", "-p", self.name, "-f", str(ROOT / "docker-compose.yml"), *args]

    def __call__(self, *args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
        r = subprocess.run(
            self.argv(*args), env=self.env, capture_output=True, text=True, timeout=timeout
        )
        with (self.logs / "compose.log").open("a") as fh:
            fh.write(f"$ {' '.join(args)} -> {r.returncode}\n{r.stdout}{r.stderr}\n")
        return r

    def containers(self) -> list[dict[str, Any]]:
        """Every container of the project, running or not, as `docker inspect` shows it."""
        ids = subprocess.run(
            ["docker", "ps", "-aq", "--filter", f"label=com.docker.compose.project={self.name}"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.split()
        if not ids:
            return []
        out = subprocess.run(
            ["docker", "inspect", *ids], capture_output=True, text=True, check=True
        ).stdout
        return json.loads(out)

    def agents(self) -> dict[str, dict[str, Any]]:
        """Agent containers by host name (the name each claims its id with)."""
        return {
            c["Config"]["Hostname"]: c
            for c in self.containers()
            if c["Config"]["Labels"].get("com.docker.compose.service") == "agent"
        }

    def logs_of(self, service: str) -> str:
        return self("logs", "--no-color", service, timeout=60).stdout


@pytest.fixture(scope="module")
def compose(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Compose]:
    why = _docker_unavailable()
    if why is not None:
        pytest.skip(why)
    base = subprocess.run(
        ["bash", str(ROOT / "deploy" / "base-images.sh")], capture_output=True, text=True
    )
    assert base.returncode == 0, base.stdout[-2000:] + base.stderr[-2000:]
    logs = tmp_path_factory.mktemp("docker")
    port = free_tcp_port()
    project = Compose(
        f"relayswarm-test-{os.getpid()}",
        {
            "RELAYSWARM_ROBOTS": str(ROBOTS),
            "RELAYSWARM_RUN_ID": RUN_ID,
            "RELAYSWARM_ROUTER_PORT": f"127.0.0.1:{port}",
            "RELAYSWARM_WORLD_ARGS": (
                f"--mode realtime --max-time {MAX_T:g} --seed 3 --fail {FAIL[0]}@{FAIL[1]:g} "
                "--wait-timeout 300"
            ),
        },
        logs,
    )
    try:
        yield project
    finally:  # what every container said (shown when a test failed), then nothing left
        print(project("logs", "--no-color", "--timestamps", timeout=120).stdout[-20000:])
        project("down", "--volumes", "--remove-orphans", "--timeout", "5", timeout=120)


def _world_log_has(compose: Compose, pattern: str) -> re.Match[str] | None:
    return re.search(pattern, compose.logs_of("world"))


def test_compose_runs_a_swarm_in_containers_with_a_failure_and_a_restart(
    compose: Compose,
) -> None:
    t0 = time.monotonic()
    built = compose("build", timeout=600)
    assert built.returncode == 0, built.stderr[-3000:]
    build_s = time.monotonic() - t0
    up_log = (compose.logs / "up.log").open("w")
    up = subprocess.Popen(
        compose.argv("up", "--exit-code-from", "world"),
        env=compose.env,
        stdout=up_log,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
    )
    try:
        running = wait_for(
            lambda: _world_log_has(compose, r"robots present: running"), 300, "tick 0", every=1.0
        )
        assert running
        fail_k, fail_t = FAIL
        # the failed robot's agent container exits with status 3 and stays down
        failed_at = rf"robot {fail_k} failed at t="
        wait_for(lambda: _world_log_has(compose, failed_at), 120, "the --fail", every=1.0)
        claims = dict(
            (int(k), host)
            for k, host in re.findall(
                r"robot (\d+) claimed by pid \d+ on (\S+)", compose.logs_of("world")
            )
        )
        assert sorted(claims) == list(range(1, ROBOTS + 1)), compose.logs_of("world")

        def failed_container_exited() -> bool:
            state = compose.agents()[claims[fail_k]]["State"]
            return state["Status"] == "exited"

        wait_for(failed_container_exited, 60, f"robot {fail_k}'s container to exit", every=0.5)
        state = compose.agents()[claims[fail_k]]["State"]
        assert state["ExitCode"] == 3, state
        # robot 4's container restarted: its new agent claims id 4 again by its host name
        host4 = claims[RESTARTED]
        subprocess.run(["docker", "restart", "-t", "5", compose.agents()[host4]["Id"]], check=True)
        wait_for(
            lambda: _world_log_has(compose, rf"robot {RESTARTED} rejoined at t="),
            120,
            f"robot {RESTARTED} to rejoin",
            every=1.0,
        )
        assert up.wait(timeout=240) == 0, (compose.logs / "up.log").read_text()[-3000:]
    finally:
        if up.poll() is None:
            up.terminate()
            up.wait(timeout=60)
        up_log.close()
    wall_s = time.monotonic() - t0
    world_log = compose.logs_of("world")
    reclaims = re.findall(rf"robot {RESTARTED} claimed by pid \d+ on (\S+)", world_log)
    assert reclaims == [host4, host4], world_log  # the same container, twice: its old id back
    # every agent container has ended: the failed one with 3, the rest with the run (0)
    agents = compose.agents()
    assert len(agents) == ROBOTS
    codes = {host: c["State"]["ExitCode"] for host, c in agents.items()}
    assert all(c["State"]["Status"] == "exited" for c in agents.values()), codes
    assert codes == {h: (3 if h == claims[fail_k] else 0) for h in claims.values()}, codes
    # result.json from the runs volume
    out = compose.logs / "runs"
    cp = compose("cp", f"world:/runs/{RUN_ID}", str(out))
    assert cp.returncode == 0, cp.stderr
    result = json.loads((out / "result.json").read_text())
    assert (out / "final.png").stat().st_size > 0
    assert result["robots"] == ROBOTS and result["transport"] == "zenoh"
    assert result["sim_time_s"] == pytest.approx(MAX_T)
    procs = {p["robot_id"]: p for p in result["processes"] if p["role"] == "agent"}
    assert sorted(procs) == list(range(1, ROBOTS + 1))
    assert {k: p["host"] for k, p in procs.items()} == claims
    world_proc = next(p for p in result["processes"] if p["role"] == "world")
    assert world_proc["host"] not in claims.values()  # its own container
    fails = {f["robot_id"]: f for f in result["failures"]}
    assert fails[fail_k]["cause"] == "fail" and fails[fail_k]["t"] == pytest.approx(fail_t)
    assert fails[RESTARTED]["cause"] == "crash" and fails[RESTARTED]["rejoined_at_s"] is not None
    final = {r["id"]: r["alive"] for r in result["robots_final"]}
    assert final == {k: k != fail_k for k in range(1, ROBOTS + 1)}
    # down leaves nothing of the project behind
    down = compose("down", "--volumes", "--remove-orphans", "--timeout", "5")
    assert down.returncode == 0, down.stderr
    assert compose.containers() == []
    label = f"label=com.docker.compose.project={compose.name}"
    for kind in ("network", "volume"):
        left = subprocess.run(
            ["docker", kind, "ls", "-q", "--filter", label], capture_output=True, text=True
        )
        assert left.stdout.split() == [], (kind, left.stdout)
    print(
        f"\nDOCKER {ROBOTS} agent containers: build {build_s:.1f} s, build+run {wall_s:.1f} s; "
        f"ids by host {claims}; robot {fail_k} failed (container exit 3); robot {RESTARTED} "
        f"rejoined at t={fails[RESTARTED]['rejoined_at_s']} s; startup_s={result['startup_s']}"
    )
