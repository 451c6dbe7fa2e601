"""The nodes as a scenario builds them (the rig's processes with their bus, and here), and the
offline simulation with the rig's link between plant and controller: both real-time
nodes (`plant_rt.node`, `controller_rt.node`) in one process on python-can's virtual bus,
stepped in lockstep by a fake clock, with the scenario's `[[faults]]` on the plant's side as in
the rig. So the DBC's quantization, the E2E monitors, the hold, the fail-safe, the degraded
mode and every seeded fault (drops, Gilbert–Elliott bursts, delay) act exactly as they do on
the bus, without the scheduler's noise. `hil sim --link` and a campaign's link axes use it; it
runs some 35 times slower than the plain lockstep simulation (about twice real time here),
which has no link.

Plant cycle k runs at k·dt, the controller answers at (k + answer_at)·dt; `inject(k, bus,
plant, ctrl)`, if given, runs after each plant cycle with a third party's bus (the tests'
spoofers).
"""
from __future__ import annotations

import time
import uuid
from typing import TYPE_CHECKING

import can
import numpy as np

from suspension_hil.can.codec import Codec
from suspension_hil.can.faults import FaultBus
from suspension_hil.can.link import Link
from suspension_hil.can.preview import SAMPLES
from suspension_hil.dbc import SUSPENSION_DBC
from suspension_hil.runtime.lifecycle import Mode
from suspension_hil.signals import (ESTIMATE_COLUMNS, LAW_PREFIX, MEASURED_COLUMNS,
                                    STATE_COLUMNS, TRUE_OUTPUT_COLUMNS)
from suspension_hil.sim.trace import Trace

if TYPE_CHECKING:
    from suspension_hil.mapping import Mapping
    from suspension_hil.scenario import Scenario


FAULT_SEED_OFFSET = 0xFA17        # the fault bus's seed is the run seed plus this


def node_codec(scenario, node: str) -> Codec:
    """Our contract's codec for `node` (PLANT or CONTROLLER); with a key file, every frame a
    secured PDU, the node's trip started in its freshness store before any frame (can.secoc)."""
    codec = Codec.from_file(SUSPENSION_DBC)
    ring = scenario.link.keys
    if ring is not None:
        from suspension_hil.can.secoc import SecOC
        codec.secure(SecOC.open(ring, scenario.link.store_dir, node, codec.db))
    return codec


def status_cycle_s(codec: Codec, name: str) -> float:
    return codec.message(name).cycle_time / 1000.0


# frame_timestamps: judge frame spacing by each frame's timestamp (kernel or sender time), so a
# node that handles a backlog late does not mistake it for a burst of losses. Off only when a
# test drives the nodes with a fake clock.
def build_plant(scenario, bus, clock=time.perf_counter, frame_timestamps=True):
    if scenario.link.map:
        return build_mapped_plant(scenario, bus, clock, frame_timestamps)
    from plant_rt.node import PlantNode
    codec = node_codec(scenario, "PLANT")
    faults = None
    if scenario.faults:
        protected = [m.frame_id for m in codec.db.messages if codec.protected(m.name)]
        bus = faults = FaultBus(bus, scenario.faults, scenario.run.seed + FAULT_SEED_OFFSET,
                                protected_ids=protected, clock=clock, armed=False)
    period = 1.0 / scenario.plant.rate_hz
    link = Link(bus, codec, {"ForceCommand": period,
                             "ControllerStatus": status_cycle_s(codec, "ControllerStatus")},
                scenario.link.monitor, frame_timestamps, static_payload=("ControllerStatus",),
                identity={"ForceCommand": ("CmdRunId", scenario.link.run_id)})
    node = PlantNode(scenario.plant, scenario.link, scenario.timing, link, scenario.run.seed,
                     scenario.steps, clock=clock, faults=faults)
    return node


def load_mapping(scenario: Scenario) -> Mapping:
    """The scenario's mapping checked against its DBC and FMU (ConfigError if not)."""
    from suspension_hil.mapping import load
    assert scenario.link.map and scenario.link.dbc, "a scenario without a mapping"
    return load(scenario.link.map, scenario.link.dbc, scenario.plant.fmu,
                scenario.plant.fmu_start)


def build_mapped_plant(scenario, bus, clock=time.perf_counter, frame_timestamps=True):
    """The plant on a user's contract: an FMU mapped onto their DBC (plant_rt.mapped)."""
    from plant_rt.mapped import MappedPlantNode
    mapping = load_mapping(scenario)
    codec = Codec.from_file(mapping.dbc, protected=mapping.protected())
    faults = None
    if scenario.faults:
        bus = faults = FaultBus(bus, scenario.faults, scenario.run.seed + FAULT_SEED_OFFSET,
                                protected_ids=[codec.message(n).frame_id
                                               for n in mapping.protected()],
                                clock=clock, armed=False)
    link = Link(bus, codec, {n: mapping.cycle_s[n] for n in mapping.received},
                scenario.link.monitor, frame_timestamps)
    return MappedPlantNode(scenario, mapping, link, clock=clock, faults=faults)


def build_controller_node(scenario, bus, clock=time.perf_counter, frame_timestamps=True):
    from controller_rt.node import ControllerNode
    codec = node_codec(scenario, "CONTROLLER")
    period = 1.0 / scenario.controller.rate_hz
    listens = {"SensorFrame": period, "PlantStatus": status_cycle_s(codec, "PlantStatus")}
    if scenario.plant.preview.enabled:            # the plant sends a PreviewFrame every 4th cycle
        listens["PreviewFrame"] = SAMPLES * period
    if scenario.plant.sends_speed:                # VehicleSpeed every speed_sensor.period_s
        listens["VehicleSpeed"] = scenario.plant.speed_sensor.period_s
    link = Link(bus, codec, listens,
                scenario.link.monitor, frame_timestamps, static_payload=("PlantStatus",))
    return ControllerNode(scenario.controller, scenario.link, scenario.timing, link,
                          capacity=scenario.steps + 1000, clock=clock)


class FakeClock:
    t = 0.0

    def __call__(self):
        return self.t


def lockstep(scenario, answer_at=0.5, inject=None):
    """Both nodes through the whole scenario; returns (plant node, controller node)."""
    channel, clock = uuid.uuid4().hex, FakeClock()
    plant_bus = can.Bus(interface="virtual", channel=channel)
    ctrl_bus = can.Bus(interface="virtual", channel=channel)
    third = can.Bus(interface="virtual", channel=channel)
    plant = build_plant(scenario, plant_bus, clock, frame_timestamps=False)
    ctrl = build_controller_node(scenario, ctrl_bus, clock, frame_timestamps=False)
    ctrl.mode = Mode.WAIT
    for _ in range(2 * scenario.link.monitor.recover_frames):   # the wait phase, as in the rig
        plant.wait_step()                 # a wait frame, answered; the run starts once the
        while ctrl.service(0):            # command monitor is valid
            pass
        plant.drain()
        if plant.peer_answered:
            break
    assert plant.peer_answered
    if plant.faults is not None:
        plant.faults.start()
    dt = 1 / scenario.plant.rate_hz
    for k in range(scenario.steps):
        clock.t = k * dt
        plant.drain()
        plant.cycle(k)
        if inject is not None:
            inject(k, third, plant, ctrl)
        clock.t = (k + answer_at) * dt
        while ctrl.service(0):
            pass
    plant.link.bus.shutdown()          # the fault bus, if any, and the bus under it
    ctrl_bus.shutdown()
    third.shutdown()
    return plant, ctrl


def rows(node) -> dict:
    return {k: v[:node.trace.rows] for k, v in node.trace.arrays.items()}


def merged_trace(plant: dict, ctrl: dict | None) -> Trace:
    """One trace per plant cycle from the nodes' records: the plant's truth and measurements,
    and the controller's estimate, sliding variable, gain, command and a plugin law's own
    signals on the cycle whose frame it answered (NaN where it answered none)."""
    n = len(plant["t"])
    x_hat = np.full((n, 4), np.nan)
    sigma, k_hat, force_cmd = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    law = {c: np.full(n, np.nan) for c in (ctrl or {}) if c.startswith(LAW_PREFIX)}
    if ctrl is not None and len(ctrl["index"]):
        idx = ctrl["index"].astype(int)
        keep = (idx >= 0) & (idx < n)
        for i, name in enumerate(ESTIMATE_COLUMNS):
            x_hat[idx[keep], i] = ctrl[name][keep]
        for out, name in ((sigma, "sigma"), (k_hat, "k_hat"), (force_cmd, "force_cmd"),
                          *((a, c) for c, a in law.items())):
            out[idx[keep]] = ctrl[name][keep]

    def block(names):
        return np.column_stack([plant[name] for name in names])
    return Trace(plant["t"], plant["road"], block(STATE_COLUMNS), block(TRUE_OUTPUT_COLUMNS),
                 block(MEASURED_COLUMNS), x_hat, force_cmd, plant["force"], sigma, k_hat,
                 plant["tyre_load_ratio"], law)


def simulate_linked(scenario) -> Trace:
    plant, ctrl = lockstep(scenario)
    return merged_trace(rows(plant), rows(ctrl))
