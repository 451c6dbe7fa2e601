#!/usr/bin/env bash
# Set up the project's virtual environment on a fresh machine: .venv (or $HIL_VENV) with the
# package installed editable. Safe to run again.
#   bash tools/setup.sh          everything the tests need: the rig, rerun-sdk, the dev tools
#                                (pytest, hypothesis, selenium, build) and the browser the
#                                web-viewer test drives (Debian's chromium), and podman,
#                                Docker Compose and debootstrap for the compose test
#   bash tools/setup.sh --rig    what the rig needs (tools/run.sh uses this): the package and
#                                rerun-sdk, no test tools, no browser
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
venv=${HIL_VENV:-$root/.venv}
python=${PYTHON:-python3}
extras=dev
if [ "${1:-}" = "--rig" ]; then
  extras=trace
fi
if ! command -v "${CC:-gcc}" >/dev/null; then   # builds the FMUs (hil export-fmu, the tests)
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    DEBIAN_FRONTEND=noninteractive apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends gcc libc6-dev >/dev/null
  else
    echo "building FMUs needs a C compiler: sudo apt-get install gcc" >&2
  fi
fi
if [ ! -x "$venv/bin/python" ]; then
  "$python" -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade pip
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -e "$root[$extras]"
# the project's bytecode, once: where PYTHONDONTWRITEBYTECODE is set (as on the machines this
# was made on) every process would otherwise compile the sources again (~0.2 s each)
"$venv/bin/python" -m compileall -q "$root/suspension_hil" "$root/plant_rt" "$root/controller_rt" >/dev/null
# numba compiles the nodes' kernel for this CPU once (~20 s), here rather than in a first run
"$venv/bin/python" -c "from suspension_hil import kernel; r = kernel.ensure_cached()
if r and r['compiled']: print(f'compiled the kernel for this CPU: {r[\"compiled\"]} functions')"
if [ "$extras" = dev ]; then
  bash "$root/tools/setup-browser.sh"
  bash "$root/tools/setup-containers.sh"
fi
echo "environment ready: $venv ($extras)"
