#!/usr/bin/env bash
# What the compose test (tests/test_compose.py) needs to build the image and run
# docker-compose.yml without a Docker Engine, from Debian's package registry: podman with the
# runc runtime, Docker Compose (it talks to podman's API) and debootstrap (tools/base-image).
# Root with apt-get installs them; anyone else is told what to run.
set -euo pipefail
packages="podman runc docker-compose debootstrap debian-archive-keyring"
missing=0
for cmd in podman runc docker-compose debootstrap; do
  command -v "$cmd" >/dev/null || missing=1
done
[ "$missing" = 0 ] && exit 0
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  # no recommends: they would add a Docker Engine (docker.io) this kind of host cannot run
  apt-get install -y -qq --no-install-recommends $packages >/dev/null
  echo "installed $packages"
else
  echo "the compose test needs: sudo apt-get install --no-install-recommends $packages" >&2
fi
