# relayswarm: the world server, the agent and a zenoh router in one small image.
#   docker build -f deploy/Dockerfile -t relayswarm .        (from the repository root)
#   docker run --rm relayswarm agent --connect tcp/HOST:7447 --run-id RUN
# Two stages: the first builds wheels (relayswarm's own and any sdist among its dependencies),
# the second installs only those wheels, so no source tree, build backend or cache is left.
# The dependencies' wheels come from pyproject.toml alone, in their own layer, so a change to the
# source rebuilds only relayswarm's wheel; pip's downloads stay in a BuildKit cache across builds.
# BuildKit is needed (RUN --mount): `docker compose build`, or DOCKER_BUILDKIT=1 docker build.
# No `# syntax=` line: it makes BuildKit fetch a frontend image from a registry, and the
# engine's built-in frontend has all this file uses.
# pip reaches PyPI as the base image's pip does: a registry's python:3.11-slim directly; the
# stand-in from deploy/base-images.sh (no image registry) with this host's CA and index settings.

FROM python:3.11-slim AS build
ENV PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY pyproject.toml ./
RUN --mount=type=cache,target=/root/.cache/pip \
    python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" > requirements.txt \
 && pip wheel --wheel-dir /wheels/deps -r requirements.txt
COPY . .
RUN --mount=type=cache,target=/root/.cache/pip pip wheel --no-deps --wheel-dir /wheels/app .

FROM python:3.11-slim
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1 \
    PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1
# The dependencies, then relayswarm alone: a source change reinstalls only relayswarm.
RUN --mount=type=bind,from=build,source=/wheels/deps,target=/wheels \
    pip install --no-index --find-links /wheels /wheels/*.whl \
 && useradd --create-home --uid 10001 --user-group relayswarm \
 && install -d -o relayswarm -g relayswarm /runs
RUN --mount=type=bind,from=build,source=/wheels/app,target=/wheels \
    pip install --no-index --no-deps /wheels/*.whl
COPY deploy/zenoh-client.json5 deploy/zenoh-router.json5 /etc/relayswarm/
USER relayswarm
WORKDIR /home/relayswarm
# The world writes result.json and final.png here (a named volume in docker-compose.yml).
VOLUME ["/runs"]
EXPOSE 7447/tcp
ENTRYPOINT ["relayswarm"]
CMD ["--help"]
