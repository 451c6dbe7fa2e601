#!/usr/bin/env bash
# The main job on a fresh machine: set up the environment if it is not there, then run `hil`.
#   bash tools/run.sh rig --scenario scenarios/rig_iso_c.toml --out runs/rig
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
venv=${HIL_VENV:-$root/.venv}
if [ ! -x "$venv/bin/hil" ]; then
  bash "$root/tools/setup.sh" --rig >&2
fi
exec "$venv/bin/hil" "$@"
