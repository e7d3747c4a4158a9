#!/usr/bin/env bash
# The offline path: build the two public images docker-compose.yml names, on a machine that
# reaches Debian's package archive and PyPI but no image registry. A user with a registry never
# needs this: `docker compose build` pulls the real python:3.11-slim and eclipse/zenoh images.
#
#   bash deploy/base-images.sh            # builds whichever of the two is missing
#   bash deploy/base-images.sh --force    # rebuilds both
#
# python:3.11-slim  a debootstrap'ed Debian bookworm root (its python3 is 3.11) with a venv at
#                   /usr/local/venv whose bin/ is first on PATH, so `python` and `pip` are 3.11's.
# eclipse/zenoh:1.10.2  that base plus eclipse-zenoh 1.10.2 and deploy/base/zenohd.py, a router
#                   that takes zenohd's `-c CONFIG` (all docker-compose.yml passes it).
#
# pip in the images reaches PyPI the way this host's pip does: the host's CA bundle (a proxy that
# re-signs TLS needs its CA there) and its index settings (PIP_INDEX_URL, PIP_EXTRA_INDEX_URL,
# PIP_TRUSTED_HOST, only http(s) ones: file:// indexes on this host are not in a container) are
# written into the image's /etc/pip.conf. Environment: RELAYSWARM_DEBIAN_MIRROR (default
# http://deb.debian.org/debian).
set -euo pipefail
cd "$(dirname "$0")/.."
BASE=python:3.11-slim
ZENOH=$(python3 - <<'PY'
import re, pathlib
text = pathlib.Path("docker-compose.yml").read_text()
print(re.search(r"image:\s*(eclipse/zenoh:\S+)", text).group(1))
PY
)
ZENOH_VERSION=${ZENOH##*:}
MIRROR=${RELAYSWARM_DEBIAN_MIRROR:-http://deb.debian.org/debian}
FORCE=0
[ "${1:-}" = "--force" ] && FORCE=1

have() { [ "$FORCE" = 0 ] && docker image inspect "$1" >/dev/null 2>&1; }
# The router stand-in is rebuilt when deploy/base/ changes (its hash is a label of the image).
STANDIN=$(cat deploy/base/* | sha256sum | cut -c1-16)
have_standin() {
  have "$ZENOH" && [ "$(docker image inspect -f '{{index .Config.Labels "relayswarm.standin"}}' "$ZENOH")" = "$STANDIN" ]
}

pip_conf() {
  # The host's view of PyPI, as a pip.conf for the image (CA bundle at the same path).
  echo "[global]"
  echo "cert = /etc/ssl/certs/ca-certificates.crt"
  echo "disable-pip-version-check = true"
  local index extra trusted
  index=$(pip config get global.index-url 2>/dev/null || true)
  index=${PIP_INDEX_URL:-$index}
  case "$index" in http*) echo "index-url = $index" ;; esac
  extra=$( { echo "${PIP_EXTRA_INDEX_URL:-}"; pip config get global.extra-index-url 2>/dev/null || true; } \
    | tr ' ' '\n' | { grep -E '^https?://' || true; } | sort -u | tr '\n' ' ')
  [ -n "$extra" ] && echo "extra-index-url = $extra"
  trusted=${PIP_TRUSTED_HOST:-$(pip config get global.trusted-host 2>/dev/null || true)}
  [ -n "$trusted" ] && echo "trusted-host = $trusted"
  return 0
}

if ! have "$BASE"; then
  command -v debootstrap >/dev/null || { echo "base-images.sh: needs debootstrap (apt-get install debootstrap)" >&2; exit 2; }
  start=$(date +%s)
  root=$(mktemp -d /var/tmp/relayswarm-rootfs.XXXXXX)
  trap 'rm -rf "$root"' EXIT
  debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates \
    bookworm "$root" "$MIRROR"
  cp /etc/ssl/certs/ca-certificates.crt "$root/etc/ssl/certs/ca-certificates.crt"
  pip_conf > "$root/etc/pip.conf"
  chroot "$root" python3 -m venv /usr/local/venv
  chroot "$root" /usr/local/venv/bin/python -m pip --version
  rm -rf "$root"/var/cache/apt/archives/*.deb "$root"/var/lib/apt/lists/* "$root"/usr/share/doc \
    "$root"/usr/share/man "$root"/usr/share/locale
  tar -C "$root" -c . | docker import \
    --change 'ENV PATH=/usr/local/venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'ENV LANG=C.UTF-8' \
    --change 'CMD ["python3"]' - "$BASE"
  rm -rf "$root"; trap - EXIT
  echo "base-images.sh: $BASE built in $(( $(date +%s) - start )) s"
fi

if ! have_standin; then
  start=$(date +%s)
  docker build -q -t "$ZENOH" --build-arg "ZENOH_VERSION=$ZENOH_VERSION" \
    --label "relayswarm.standin=$STANDIN" \
    -f deploy/base/zenoh.Dockerfile deploy/base
  echo "base-images.sh: $ZENOH built in $(( $(date +%s) - start )) s"
fi
