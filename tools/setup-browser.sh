#!/usr/bin/env bash
# Debian's Chromium and ChromeDriver for the web-viewer test (tests/test_trace.py), from the
# package registry. Root with apt-get installs them; anyone else is told what to run.
set -euo pipefail
if command -v chromium >/dev/null && command -v chromedriver >/dev/null; then
  exit 0
fi
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends chromium chromium-driver >/dev/null
  echo "installed chromium and chromium-driver"
else
  echo "the web-viewer test needs: sudo apt-get install chromium chromium-driver" >&2
fi
