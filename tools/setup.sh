#!/usr/bin/env bash
# Set up the project's virtual environment on a fresh machine: .venv (or $HIL_VENV) with the
# package and its dev tools (rerun-sdk, pytest, selenium, ...) installed editable, and the
# browser the web-viewer test drives (Debian's chromium). Safe to run again.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
venv=${HIL_VENV:-$root/.venv}
python=${PYTHON:-python3}
if [ ! -x "$venv/bin/python" ]; then
  "$python" -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade pip
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -e "$root[dev]"
bash "$root/tools/setup-browser.sh"
echo "environment ready: $venv"
