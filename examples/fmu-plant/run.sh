#!/usr/bin/env bash
# The example in one command: the quarter car exported as an FMU, a damper ECU (the skyhook
# example, told this DBC's names) on the bus, and the rig running the FMU plant on chassis.dbc
# against it. The run folder goes to ${1:-runs/fmu-plant}.
#   PORT=N bash examples/fmu-plant/run.sh [OUT] [hil rig options, e.g. --log bus.blf]
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/../.." && pwd)
out=${1:-runs/fmu-plant}
port=${PORT:-43113}
py=${PYTHON:-$root/.venv/bin/python}
[ -x "$py" ] || py=python3
"$py" -m suspension_hil.cli export-fmu "$here/quarter_car.fmu"
"$py" "$root/examples/external-ecu/skyhook_ecu.py" --dbc "$here/chassis.dbc" --interface hil_udp \
  --port "$port" --sensor ChassisSensors:BodyAccel --command DamperDemand:ForceDemand --echo '' \
  --set DemandMode=1 --status '' --plant-status '' &
ecu=$!
trap 'kill $ecu 2>/dev/null || true' EXIT
"$py" -m suspension_hil.cli rig --quiet --scenario "$here/scenario.toml" --dbc "$here/chassis.dbc" \
  --map "$here/map.toml" --controller external --port "$port" --no-trace --out "$out" "${@:2}"
wait $ecu
