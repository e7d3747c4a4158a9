"""docker-compose.yml, deploy/Dockerfile and the zenoh configs, checked without a docker engine.

These need no docker engine (tests/test_docker.py runs the file in real containers): the
compose file is validated against the published Compose Specification schema (the copy
vendored by check-jsonschema, run as its CLI), the commands it gives each service are parsed
by relayswarm's own command line, and those exact commands (with the router's host name
swapped for loopback) run a small real swarm.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import subprocess
import sys
import threading
from importlib.metadata import version
from pathlib import Path
from typing import Any

import pytest
import zenoh
from ruamel.yaml import YAML

from common.zenoh_config import ZenohSettings, free_tcp_port
from tests.conftest import CLI, read_result, wait_for

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = ROOT / "docker-compose.yml"
DOCKERFILE = ROOT / "deploy" / "Dockerfile"
ROUTER_CONF = ROOT / "deploy" / "zenoh-router.json5"
CLIENT_CONF = ROOT / "deploy" / "zenoh-client.json5"

CLI_CHECK = [sys.executable, "-m", "check_jsonschema"]
_VAR = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(?::-([^}]*))?\}")


def _validate(path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*CLI_CHECK, "--builtin-schema", "vendor.compose-spec", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )


def _load(path: Path = COMPOSE) -> dict[str, Any]:
    return YAML(typ="safe").load(path.read_text())


def _interpolate(value: str, env: dict[str, str]) -> str:
    """Compose's `${VAR}` / `${VAR:-default}` (the only forms this file may use)."""
    rest = _VAR.sub("", value.replace("$$", ""))
    assert "$" not in rest, f"unsupported interpolation in {value!r}"
    return _VAR.sub(lambda m: env.get(m[1]) or (m[2] or ""), value).replace("$$", "$")


def _command(service: dict[str, Any], env: dict[str, str]) -> list[str]:
    """The argv compose hands the entry point: list form as is, string form split like a shell."""
    cmd = service["command"]
    if isinstance(cmd, str):
        return shlex.split(_interpolate(cmd, env))
    return [_interpolate(str(a), env) for a in cmd]


def _parse(argv: list[str]) -> dict[str, Any]:
    """Parse argv with relayswarm's own CLI (no side effects): unknown options raise."""
    from typer.main import get_command

    from relayswarm.cli import app

    group = get_command(app)
    sub = group.get_command(None, argv[0])  # type: ignore[attr-defined]
    assert sub is not None, f"relayswarm has no command {argv[0]!r}"
    return dict(sub.make_context(argv[0], argv[1:]).params)


def _option(argv: list[str], flag: str) -> list[str]:
    return [argv[i + 1] for i, a in enumerate(argv) if a == flag]


# ------------------------------------------------------------------ the compose specification


@pytest.mark.e2e
def test_compose_file_validates_against_the_compose_spec() -> None:
    r = _validate(COMPOSE)
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.parametrize(
    "mutate",
    [
        lambda d: d["services"]["agent"].update(comand=["agent"]),  # a misspelt key
        lambda d: d["services"]["agent"]["deploy"].update(replicas=[20]),  # a wrong type
        lambda d: d["services"]["world"].update(depends_on="router"),  # not a list or map
    ],
    ids=["unknown-key", "wrong-type", "bad-depends-on"],
)
@pytest.mark.e2e
def test_the_schema_check_rejects_a_broken_compose_file(tmp_path: Path, mutate: Any) -> None:
    """The validator really reads the file: each of these small breakages fails it."""
    doc = _load()
    mutate(doc)
    broken = tmp_path / "docker-compose.yml"
    broken.write_text(json.dumps(doc))  # JSON is YAML
    assert _validate(broken).returncode != 0


# ------------------------------------------------------------------ what the services run


def test_services_and_their_commands_parse_with_the_relayswarm_cli() -> None:
    doc = _load()
    services = doc["services"]
    assert set(services) >= {"router", "world", "agent"}
    router, world, agent = services["router"], services["world"], services["agent"]
    # The router: the official image, pinned to the zenoh release the Python package uses.
    image, _, tag = router["image"].partition(":")
    assert image == "eclipse/zenoh"
    assert tag == version("eclipse-zenoh"), "pin eclipse/zenoh to the eclipse-zenoh version"
    mounts = {v.split(":")[1]: v.split(":")[0] for v in router["volumes"]}
    config_in_container = router["command"][router["command"].index("-c") + 1]
    assert (ROOT / mounts[config_in_container]).resolve() == ROUTER_CONF
    assert any(str(p).split(":")[-1].startswith("7447") for p in router["ports"])

    w = _command(world, {})
    a = _command(agent, {})
    wp, ap = _parse(w), _parse(a)
    assert w[0] == "world" and a[0] == "agent"
    assert wp["connect"] == ap["connect"] == ["tcp/router:7447"]
    assert not wp["listen"], "the world is a client of the router: nothing to listen on"
    assert ap["robot_id"] is None, "agents claim their ids"
    assert wp["run_id"] == ap["run_id"] == "compose"
    assert (wp["robots"], wp["scenario"]) == (20, "office")
    assert int(_interpolate(agent["deploy"]["replicas"], {})) == wp["robots"]
    assert (
        str(wp["zenoh_config"]) == str(ap["zenoh_config"]) == "/etc/relayswarm/zenoh-client.json5"
    )
    assert "/etc/relayswarm/" in _dockerfile_text() and CLIENT_CONF.is_file()
    for svc in (world, agent):
        assert svc["build"]["dockerfile"] == "deploy/Dockerfile"
        assert (ROOT / svc["build"]["context"] / svc["build"]["dockerfile"]).resolve() == DOCKERFILE


def test_every_setting_comes_from_a_documented_environment_variable() -> None:
    text = COMPOSE.read_text()
    used = set(_VAR.findall(text))
    assert {name for name, _ in used} >= {
        "RELAYSWARM_ROBOTS",
        "RELAYSWARM_SCENARIO",
        "RELAYSWARM_RUN_ID",
        "RELAYSWARM_ROUTER",
    }
    header = "\n".join(line for line in text.splitlines() if line.startswith("#"))
    for name, default in used:
        assert name == "RELAYSWARM_WORLD_ARGS" or default, f"${{{name}}} needs a default"
        assert f"{name}={default}" in header, f"document {name} and its default in the header"
    env = {
        "RELAYSWARM_ROBOTS": "7",
        "RELAYSWARM_SCENARIO": "open",
        "RELAYSWARM_RUN_ID": "lab",
        "RELAYSWARM_ROUTER": "tcp/10.0.0.5:7447",
        "RELAYSWARM_WORLD_ARGS": "--seed 3 --max-time 600",
    }
    services = _load()["services"]
    w, a = _parse(_command(services["world"], env)), _parse(_command(services["agent"], env))
    assert (w["robots"], w["scenario"], w["run_id"], w["seed"], w["max_time"]) == (
        7,
        "open",
        "lab",
        3,
        600.0,
    )
    assert w["connect"] == a["connect"] == ["tcp/10.0.0.5:7447"] and a["run_id"] == "lab"


# ------------------------------------------------------------------ the Dockerfile


def _dockerfile_text() -> str:
    return DOCKERFILE.read_text()


def _instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with continuation lines joined and comments dropped."""
    out: list[tuple[str, str]] = []
    pending = ""
    for line in _dockerfile_text().splitlines():
        if not pending and (not line.strip() or line.lstrip().startswith("#")):
            continue
        pending += line.rstrip()
        if pending.endswith("\\"):
            pending = pending[:-1] + " "
            continue
        word, _, rest = pending.strip().partition(" ")
        out.append((word.upper(), rest.strip()))
        pending = ""
    return out


def test_dockerfile_is_slim_non_root_and_runs_relayswarm() -> None:
    ins = _instructions()
    froms = [a for i, a in ins if i == "FROM"]
    assert froms and all(f.split()[0] == "python:3.11-slim" for f in froms)
    final = ins[max(k for k, (i, _) in enumerate(ins) if i == "FROM") :]
    users = [a for i, a in final if i == "USER"]
    assert users and users[-1].split(":")[0] not in ("root", "0")
    entry = [a for i, a in final if i == "ENTRYPOINT"]
    assert entry and json.loads(entry[-1]) == ["relayswarm"]
    final_runs = " ".join(a for i, a in final if i == "RUN")
    for tool in ("gcc", "build-essential", "apt-get install", "make "):
        assert tool not in final_runs, f"the final stage installs {tool!r}"
    assert "--no-index" in final_runs, "the final stage installs only the built wheels"


def test_dockerignore_lets_in_what_the_wheel_needs() -> None:
    allowed = {
        line[1:].rstrip("/")
        for line in (DOCKERFILE.parent / "Dockerfile.dockerignore").read_text().splitlines()
        if line.startswith("!")
    }
    import tomllib

    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    packages = {
        p.rstrip("*") for p in pyproject["tool"]["setuptools"]["packages"]["find"]["include"]
    }
    assert packages | {"pyproject.toml", "README.md"} <= allowed
    copied = [a.split()[:-1] for i, a in _instructions() if i == "COPY" and "--from" not in a]
    for sources in copied:
        for src in sources:
            assert src == "." or src in allowed, f"COPY {src} is excluded by the dockerignore"
            assert (ROOT / src).exists()


# ------------------------------------------------------------------ the zenoh configs


def test_router_config_is_accepted_by_zenoh_and_routes(tmp_path: Path) -> None:
    """zenoh itself rejects unknown keys, so loading the file is zenoh's own validation."""
    conf = zenoh.Config.from_file(str(ROUTER_CONF))
    assert json.loads(conf.get_json("mode")) == "router"
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/0.0.0.0:7447"]
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = ZenohSettings(mode="router", listen=(ep,), config_file=ROUTER_CONF)
    client = ZenohSettings(mode="client", connect=(ep,), config_file=CLIENT_CONF)
    got: list[bytes] = []
    with (
        zenoh.open(router.to_config()),
        zenoh.open(client.to_config()) as a,
        zenoh.open(client.to_config()) as b,
    ):
        b.declare_subscriber("t/x", lambda s: got.append(s.payload.to_bytes()))
        wait_for(lambda: (a.put("t/x", b"hi"), got)[1], 10, "a message through the router")


def test_client_config_waits_for_a_router_that_starts_late() -> None:
    """Containers start in any order: with zenoh-client.json5 a client waits for the router."""
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    client = ZenohSettings(mode="client", connect=(ep,), config_file=CLIENT_CONF)
    opened: list[Any] = []
    errors: list[BaseException] = []

    def connect() -> None:
        try:
            opened.append(zenoh.open(client.to_config()))
        except BaseException as err:
            errors.append(err)

    t = threading.Thread(target=connect, daemon=True)
    t.start()
    t.join(1.0)
    assert t.is_alive() and not errors, f"the client gave up at once: {errors}"
    with zenoh.open(ZenohSettings(mode="router", listen=(ep,)).to_config()):
        t.join(30)
        assert opened and not errors
        opened[0].close()


# ------------------------------------------------------------------ the compose commands, run


def _spawn(argv: list[str], log: Path, procs: list[subprocess.Popen[bytes]]) -> None:
    with log.open("wb") as fh:
        procs.append(
            subprocess.Popen(
                [*CLI, *argv], stdin=subprocess.DEVNULL, stdout=fh, stderr=subprocess.STDOUT
            )
        )


@pytest.mark.e2e
def test_the_compose_commands_run_a_swarm(
    tmp_path: Path, reaper: list[subprocess.Popen[bytes]]
) -> None:
    """router, world and 2 agents with the compose file's own argv; only paths are local."""
    port = free_tcp_port()
    env = {
        "RELAYSWARM_ROBOTS": "2",
        "RELAYSWARM_RUN_ID": "composetest",
        "RELAYSWARM_ROUTER": f"tcp/127.0.0.1:{port}",
        "RELAYSWARM_WORLD_ARGS": "--max-time 5 --seed 2 --wait-timeout 60",
    }
    services = _load()["services"]

    def local(argv: list[str]) -> list[str]:
        return [
            a.replace("/etc/relayswarm/", f"{ROOT}/deploy/").replace("/runs/", f"{tmp_path}/")
            for a in argv
        ]

    world = local(_command(services["world"], env))
    agent = local(_command(services["agent"], env))
    # Clients first, the router last: the client config makes them wait for it.
    _spawn(world, tmp_path / "world.log", reaper)
    for k in range(2):
        _spawn(agent, tmp_path / f"agent-{k}.log", reaper)
    router = ["router", "--zenoh-config", str(ROUTER_CONF), "--listen", f"tcp/127.0.0.1:{port}"]
    _spawn(router, tmp_path / "router.log", reaper)
    world_proc = reaper[0]
    try:
        world_proc.wait(timeout=120)
    except subprocess.TimeoutExpired:
        pytest.fail("the world did not finish:\n" + (tmp_path / "world.log").read_text()[-3000:])
    assert world_proc.returncode == 0, (tmp_path / "world.log").read_text()[-3000:]
    result = read_result(tmp_path / "composetest")
    assert result["ticks"] == round(5 / result["dt_s"]) and len(result["robots_final"]) == 2
    assert sorted(p["robot_id"] for p in result["processes"] if p["role"] == "agent") == [1, 2]
    for p in reaper[1:]:
        p.send_signal(signal.SIGTERM)
    for p in reaper[1:3]:  # agents leave cleanly on SIGTERM
        assert p.wait(timeout=30) == 0, os.fspath(tmp_path)
