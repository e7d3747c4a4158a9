# relayswarm over several containers (or machines): a zenoh router, the world server, N agents.
#
#   docker compose up --build --exit-code-from world   # ends with the run, the world's status
#   docker compose cp world:/runs ./runs          # result.json and final.png of the run
#   docker compose down
#
# Only the world is attached: `up` ends when the world does, with its status (--exit-code-from
# world), and the run's end ends every agent (exit 0). `docker compose logs agent` shows theirs.
# `--fail K@T` in RELAYSWARM_WORLD_ARGS fails robot K inside the world: its agent container
# exits with status 3 and stays down (agents have no restart policy: a dead robot stays dead);
# the world and the rest go on (an attached agent's exit would make --exit-code-from stop all). `docker compose restart agent` (or a container's own restart) claims again,
# by host name: a restarted container gets its old id back while that id is free.
# No image registry? `bash deploy/base-images.sh` first builds the two public base images this
# file names (python:3.11-slim, eclipse/zenoh) from Debian's archive and PyPI.
#
# Every setting comes from the environment (or an .env file beside this one); defaults:
#   RELAYSWARM_ROBOTS=20              robots the world simulates and waits for (and agents started)
#   RELAYSWARM_SCENARIO=office        open, office, or a .toml path inside the world container
#   RELAYSWARM_RUN_ID=compose         the <run> part of every key
#   RELAYSWARM_ROUTER=tcp/router:7447 the endpoint the world and every agent connect to
#   RELAYSWARM_ROUTER_PORT=7447       host port the router is published on, for robots elsewhere
#   RELAYSWARM_WORLD_ARGS=            more `relayswarm world` options, e.g. "--seed 3 --max-time 60"
# Multicast scouting does not cross docker networks: every endpoint here is explicit.

name: relayswarm

x-relayswarm: &relayswarm
  image: relayswarm:latest
  build:
    context: .
    dockerfile: deploy/Dockerfile
  init: true
  depends_on:
    - router
  networks:
    - swarm

services:
  router:
    # zenohd, the same zenoh release as the eclipse-zenoh Python package relayswarm pins.
    image: eclipse/zenoh:1.10.2
    init: true
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./deploy/zenoh-router.json5:/etc/zenoh/router.json5:ro
    ports:
      - "${RELAYSWARM_ROUTER_PORT:-7447}:7447/tcp"
    restart: unless-stopped
    # Not attached: `docker compose up` ends once the world and the agents have ended.
    attach: false
    networks:
      - swarm

  world:
    <<: *relayswarm
    # A client of the router: no listening socket of its own.
    command: >-
      world
      --connect ${RELAYSWARM_ROUTER:-tcp/router:7447}
      --zenoh-config /etc/relayswarm/zenoh-client.json5
      --run-id ${RELAYSWARM_RUN_ID:-compose}
      --scenario ${RELAYSWARM_SCENARIO:-office}
      --robots ${RELAYSWARM_ROBOTS:-20}
      --out /runs/${RELAYSWARM_RUN_ID:-compose}
      ${RELAYSWARM_WORLD_ARGS:-}
    volumes:
      - runs:/runs

  agent:
    <<: *relayswarm
    # No --robot-id: each agent claims a free id from the world. Its name is the container's
    # host name, so a restarted container gets its old id back while that id is free.
    command:
      - agent
      - --connect
      - ${RELAYSWARM_ROUTER:-tcp/router:7447}
      - --zenoh-config
      - /etc/relayswarm/zenoh-client.json5
      - --run-id
      - ${RELAYSWARM_RUN_ID:-compose}
      # containers start in any order, and a busy host takes a while to start 20 of them
      - --claim-timeout
      - "300"
    # Not attached (see the top): an agent that ends first must not stop the run.
    attach: false
    deploy:
      replicas: ${RELAYSWARM_ROBOTS:-20}

networks:
  swarm: {}

volumes:
  runs: {}
