# syntax=docker/dockerfile:1
# relayswarm: the world server, the agent and a zenoh router in one small image.
#   docker build -f deploy/Dockerfile -t relayswarm .        (from the repository root)
#   docker run --rm relayswarm agent --connect tcp/HOST:7447 --run-id RUN
# Two stages: the first builds wheels (relayswarm's own and any sdist among its dependencies),
# the second installs only those wheels, so no source tree, build backend or cache is left.

FROM python:3.11-slim AS build
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1
WORKDIR /src
COPY . .
RUN pip wheel --wheel-dir /wheels .

FROM python:3.11-slim
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1 \
    PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1
RUN --mount=type=bind,from=build,source=/wheels,target=/wheels \
    pip install --no-index --find-links /wheels relayswarm \
 && useradd --create-home --uid 10001 --user-group relayswarm \
 && install -d -o relayswarm -g relayswarm /runs
COPY deploy/zenoh-client.json5 deploy/zenoh-router.json5 /etc/relayswarm/
USER relayswarm
WORKDIR /home/relayswarm
# The world writes result.json and final.png here (a named volume in docker-compose.yml).
VOLUME ["/runs"]
EXPOSE 7447/tcp
ENTRYPOINT ["relayswarm"]
CMD ["--help"]
