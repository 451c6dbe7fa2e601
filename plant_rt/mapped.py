"""The plant node for a user's contract: an FMU (or, with none, the native quarter car under
its exported FMU's variable names) stepped at the rig's rate, its outputs sent in the signals
of any DBC and its inputs taken from received ones, as a mapping says (suspension_hil.mapping).

Each cycle k, as the quarter-car plant does: poll the monitors of the messages it receives; set
each FMU input from the newest frame its message's monitor vouches for (through the entry's
conversion), or its `fail_safe` value while that message is not valid (the fail-safe, counted
and said in the events), or from the rig's road and clock; read the outputs at t[k] (with
those inputs: direct feedthrough) and send every mapped message whose cycle time is due; then
step the FMU to t[k+1]. A value received before cycle k is so sent back, by a pass-through FMU,
at cycle k + 1. Between cycles it waits on the bus, so a frame is judged the moment it arrives.

Lifecycle: configure -> wait (the sent messages go out at their cycle time, with the FMU's
initial outputs, until every received message is valid: the ECU has answered) -> active
(degraded while a fail-safe is engaged) -> stopped. The same real-time loop, deadline counts,
overrun policy and stop reporting as the quarter-car plant (plant_rt.node).
"""
from __future__ import annotations

import logging
import time
from typing import Any, Callable
import zlib

import numpy as np

from plant_rt.run import PlantRun
from suspension_hil import kernel
from suspension_hil.can.faults import FaultBus
from suspension_hil.can.link import Link
from suspension_hil.fmu.model import FmuModel, FmuStepError
from plant_rt.native import NativeModel
from suspension_hil.mapping import Mapping, convert
from suspension_hil.runtime.cycle import PeriodicLoop, TimingConfig
from suspension_hil.runtime.lifecycle import Mode, StopReason
from suspension_hil.runtime.record import Columns

log = logging.getLogger(__name__)


def build_model(mapping: Mapping, scenario: Any, steps: int) -> Any:
    """The mapping's FMU, instantiated once; or the native quarter car when it names none."""
    period = 1.0 / scenario.plant.rate_hz
    if not mapping.fmu:
        return NativeModel(scenario.plant.actual_params(), mapping.fmu_inputs,
                           mapping.fmu_outputs, mapping.start, period, steps,
                           contact=scenario.plant.tyre_contact)
    return FmuModel(mapping.fmu, mapping.fmu_inputs, mapping.fmu_outputs, mapping.start,
                    period, steps, field="fmu.path", interface=mapping.interface,
                    substeps=mapping.substeps)


class MappedPlantNode(PlantRun):
    def __init__(self, scenario: Any, mapping: Mapping, link: Link,
                 clock: Callable[[], float] = time.perf_counter,
                 faults: FaultBus | None = None) -> None:
        self.mapping, self.link, self.clock, self.faults = mapping, link, clock, faults
        self.timing: TimingConfig = scenario.timing
        self.link_config = scenario.link
        self.rate_hz = scenario.plant.rate_hz
        self.period = 1.0 / self.rate_hz
        self.steps = scenario.steps
        self.model = build_model(mapping, scenario, self.steps)
        self.compiled_code = kernel.warm_plant()   # loaded now, not in the loop
        road = scenario.plant.road_spec(scenario.run.seed)
        self.road = road.heights(np.arange(self.steps + 1) * self.period)
        self.road_velocity = np.diff(self.road) / self.period
        self._out_index = {v: i for i, v in enumerate(mapping.fmu_outputs)}
        self._every = {name: max(1, round(mapping.cycle_s[name] / self.period))
                       for name in mapping.sent}
        self._latest: dict[str, dict[str, Any] | None] = {}       # message -> newest values its monitor took
        self._ever_valid = {name: False for name in mapping.received}
        self.columns = mapping.columns()
        # per received message, the CRC-32 of the newest frame taken at each cycle: which frame
        # of a log the plant had, for `hil replay` (rig.replay_plant)
        self._taken = {name: float("nan") for name in mapping.received}
        self.taken_columns = tuple(f"{name}.frame" for name in mapping.received)
        self._row: dict[str, Any] = {}                     # this cycle's input columns, reused
        self._out = [0.0] * len(mapping.fmu_outputs)   # y[k] as sent, reused
        self.trace = Columns(self.steps, ("t", "wall_time", "fail_safe", "mode",
                                          *self.columns, *self.taken_columns))
        self.loop = PeriodicLoop(self.period, self.timing, self.steps, wait=self.handle,
                                 clock=clock)
        self.mode = Mode.CONFIGURE
        self.fail_safe = False
        self.fail_safe_engaged = self.fail_safe_released = 0
        self.events: list[Any] = []
        self.stopped_by: StopReason | None = None
        self.stop_detail = ""
        self.deadline_misses = 0         # cycles a received message was not valid (once it was)
        self.start_signal: dict[str, Any] | None = None
        self.rt_report: dict[str, Any] = {}
        self.fmu_report: dict[str, Any] | None = None
        self.discarded_before_ready = 0
        self.recorded_valid: dict[str, Any] | None = None  # replay: each message's validity per cycle

    # frames -----------------------------------------------------------------------------
    def handle(self, timeout: float) -> bool:
        came, frame = self.link.receive(timeout, self.clock)
        if frame is not None and frame.name in self._ever_valid:
            self._latest[frame.name] = frame.values
            self._taken[frame.name] = float(zlib.crc32(frame.data))
            if self.mode == Mode.WAIT and self.start_signal is None and self._all_valid():
                self.start_signal = {"frame": frame.name, "id": f"0x{frame.frame_id:X}",
                                     "data": frame.data.hex().upper(),
                                     "at_monotonic_s": time.monotonic()}
        return came

    def _all_valid(self) -> bool:
        return all(self.link.monitor(n).valid for n in self.mapping.received)

    def quiet_s(self) -> float:
        return max(self.loop.next_due - self.loop.spin - time.perf_counter(), 0.0)

    # one cycle --------------------------------------------------------------------------
    def cycle(self, k: int, _due: float = 0.0) -> None:
        now = self.clock()
        valid = {name: self.link.monitor(name).poll(now) for name in self.mapping.received}
        if self.recorded_valid is not None:      # a replay takes the recorded plant's judgement
            valid = {name: bool(v[k]) for name, v in self.recorded_valid.items()}
        for name, ok in valid.items():
            self._ever_valid[name] |= ok
        lost = [n for n, ok in valid.items() if not ok]
        self.deadline_misses += any(self._ever_valid[n] for n in lost)
        if lost and not self.fail_safe:
            self.fail_safe, self.fail_safe_engaged = True, self.fail_safe_engaged + 1
            self.events.append((k, f"fail-safe engaged: {', '.join(lost)} not valid"))
        elif not lost and self.fail_safe:
            self.fail_safe, self.fail_safe_released = False, self.fail_safe_released + 1
            self.events.append((k, "fail-safe released"))
        self.mode = Mode.DEGRADED if self.fail_safe else Mode.ACTIVE
        row = self._inputs(k, valid)
        try:
            self.model.read()               # y[k] with u[k] set (the FMU's direct feedthrough)
            out = self._out
            out[:] = self.model.values_out[:len(out)]
            for name, every in self._every.items():
                if k % every == 0:
                    self._send(name, out)
            self.model.advance()            # to t[k+1], on the inputs read() set
        except FmuStepError as err:
            self._model_failed(k, str(err))
            return
        self._record(k, row, out)

    def _inputs(self, k: int, valid: dict[str, Any]) -> dict[str, Any]:
        """Every FMU input for this cycle; returns the trace's input columns."""
        vi, row = self.model.values_in, self._row
        for i, m in enumerate(self.mapping.inputs):
            if m.source:
                value = (self.road[min(k, len(self.road) - 1)] if m.source == "road_height"
                         else self.road_velocity[min(k, len(self.road_velocity) - 1)]
                         if m.source == "road_velocity" else k * self.period)
                row[m.source] = value
            else:
                values = self._latest.get(m.message)
                signal = values[m.signal] if values is not None and valid[m.message] else None
                row[f"{m.message}.{m.signal}"] = np.nan if signal is None else signal
                value = m.fail_safe if signal is None else convert(m, signal)
            vi[i] = value
        return row

    def _send(self, name: str, out: Any) -> None:
        values = {m.signal: convert(m, out[self._out_index[m.variable]])
                  for m in self.mapping.outputs if m.message == name}
        self.link.send(name, values)

    def _record(self, k: int, row: dict[str, Any], out: Any) -> None:
        tr = self.trace
        tr["t"][k], tr["wall_time"][k] = k * self.period, time.time()
        tr["fail_safe"][k], tr["mode"][k] = self.fail_safe, int(self.mode)
        for column, value in row.items():
            tr[column][k] = value
        for m in self.mapping.outputs:
            tr[f"{m.message}.{m.signal}"][k] = convert(m, out[self._out_index[m.variable]])
        for name, column in zip(self.mapping.received, self.taken_columns):
            tr[column][k] = self._taken[name]
        tr.rows = k + 1

    def _model_failed(self, k: int, why: str) -> None:
        if not self.fail_safe:
            self.fail_safe, self.fail_safe_engaged = True, self.fail_safe_engaged + 1
        self.events.append((k, f"fail-safe engaged: {why}"))
        log.error("plant: %s", why)
        self.stop(StopReason.MODEL_FAILED, why)

    # the run ----------------------------------------------------------------------------
    def wait_for_peer(self) -> bool:
        """Send the mapped messages at their cycle time (the FMU's initial outputs) until
        every received message is valid, the node is stopped or `peer_timeout_s` runs out."""
        self.mode = Mode.WAIT
        self.model.read()
        start, k = self.clock(), 0
        while self.clock() - start < self.link_config.peer_timeout_s:
            if self.stopped_by is not None:
                return False
            if self.mapping.received and self._all_valid() or not self.mapping.received:
                return True
            for name, every in self._every.items():
                if k % every == 0:
                    self._send(name, self.model.values_out)
            due = start + (k + 1) * self.period
            while (left := due - self.clock()) > 0:
                self.handle(left)
            k += 1
        return False

    def run(self) -> dict[str, Any]:
        self.get_ready()
        if not self.wait_for_peer():
            if self.stopped_by is None:
                self.stop(StopReason.PEER_NEVER_APPEARED,
                          f"no valid {', '.join(self.mapping.received)} within "
                          f"{self.link_config.peer_timeout_s:g} s (link.peer_timeout_s)")
            return self.finish()
        return self.timed_run()

    def finish(self) -> dict[str, Any]:
        self.mode = Mode.STOPPED
        self.fmu_report = self.model.report()
        self.model.close()
        return self.report()

    def trace_rows(self) -> int:
        return min(self.trace.rows, self.loop.stats.cycles)

    def trace_signals(self) -> dict[str, Any]:
        """Rerun: every mapped signal under plant/signals, and the plant's state."""
        arrays = self.trace.arrays
        return {"plant/signals": {c: arrays[c] for c in self.columns},
                "plant/state": {"fail_safe": arrays["fail_safe"], "mode": arrays["mode"]}}

    def report(self) -> dict[str, Any]:
        return {"node": "plant", "mapped": True, "cycles": self.trace.rows,
                "steps_planned": self.steps, "compiled_code": self.compiled_code,
                "stopped_by": (self.stopped_by or StopReason.END_OF_RUN).value,
                "stop_detail": self.stop_detail, "stopped_at": self.stopped_at,
                "run_started_at": self.run_started_at, "run_ended_at": self.run_ended_at,
                "host_steal_s": self.host_steal_s,
                "start_signal": self.start_signal, "realtime": self.rt_report,
                "discarded_before_ready": self.discarded_before_ready,
                "loop": self.loop.stats.summary(), "fail_safe_engaged": self.fail_safe_engaged,
                "fail_safe_released": self.fail_safe_released, "events": self.events,
                "deadline_misses": self.deadline_misses, "latency_us": {},
                "link": self.link.report(),
                "faults": self.faults.report() if self.faults is not None else {},
                "fmu": self.fmu_report or self.model.report(),
                "mapping": {"dbc": self.mapping.dbc, "map": self.mapping.map_file}}
