"""suspension-hil: a real-time soft-HiL rig for active vehicle suspension over CAN.

The two nodes live beside this package (`plant_rt`, `controller_rt`); everything they share and
everything around them is here, one subpackage per concept, lower layers first:

- `config`: read once, validate (errors name the field and the value), freeze
- `can`: the CAN link (codec, E2E, receive monitor, fault injection, transports, bus load)
- `runtime`: the real-time runtime (periodic loop, lifecycle, per-cycle records, Rerun traces)
- `vehicle`: the quarter-car model both nodes share, ISO 8608 statistics
- `signals`: the one list of trace and Rerun names
- `scenario`: a whole run's configuration (the only config that knows both nodes)
- `sim`: the offline lockstep simulation and its metrics
- `rig`: the launcher of the two real-time processes and their run folder
- `reports`: the paper's reproduction and plots
- `bench`: the benchmark suite and its baselines
- `cli`: `hil` and its subcommands
"""
from suspension_hil import mf4 as _mf4

_mf4.install()          # python-can loads without asammdf (pandas) until an MF4 file is asked for
