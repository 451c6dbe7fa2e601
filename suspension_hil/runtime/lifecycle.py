"""The lifecycle every node reports, why a node stopped, and what that means as an exit code.

Modes go on the bus (CmdMode, PlantMode, CtrlMode); a stop reason goes into the node's report
and picks its exit code from one table, so callers branch on the enum, never on words.
"""
from __future__ import annotations

import logging
import signal
import sys
from enum import IntEnum, StrEnum
from typing import Any, Callable


class Mode(IntEnum):
    """Lifecycle of a node, sent in its frames (CmdMode, PlantMode, CtrlMode)."""
    CONFIGURE = 0
    WAIT = 1
    ACTIVE = 2
    DEGRADED = 3
    STOPPED = 4


# SensorClipFlags bit 3 (the DBC says so): a SensorFrame of the plant's wait phase, at rest and
# no run cycle. The answer to one starts the plant's run; the controller's run counts from the
# first frame without it.
SENSOR_WAIT = 8


class StopReason(StrEnum):
    """Why a node's run ended (the value is what its report says)."""
    END_OF_RUN = "end of run"
    SIGNAL = "signal"
    PEER_NEVER_APPEARED = "peer never appeared"
    PEER_STOPPED = "peer stopped"
    PEER_SILENT = "peer silent"
    HALTED = "overruns in a row"
    MODEL_FAILED = "plant model failed"       # a plant FMU's step failed (fail-safe, then stop)


EXIT_OK, EXIT_BAD_INPUT, EXIT_NO_PEER, EXIT_HALTED, EXIT_UNWRITTEN = 0, 2, 3, 4, 5
EXIT_MODEL_FAILED = 6
EXIT_INTERRUPTED = 130              # the launcher's, as a shell's for SIGINT
EXIT_CODES = {StopReason.END_OF_RUN: EXIT_OK, StopReason.SIGNAL: EXIT_OK,
              StopReason.PEER_STOPPED: EXIT_OK, StopReason.PEER_SILENT: EXIT_OK,
              StopReason.PEER_NEVER_APPEARED: EXIT_NO_PEER, StopReason.HALTED: EXIT_HALTED,
              StopReason.MODEL_FAILED: EXIT_MODEL_FAILED}


STOPS: list[str] = []           # the stop signals this process received (names), in order


def note_stop_signals() -> dict[signal.Signals, Any]:
    """From here on SIGINT and SIGTERM are noted in STOPS, not raised, so that a stop at any
    moment is acted on where the caller checks, with everything recorded written (a raised
    KeyboardInterrupt would cut a file or an import in half). Returns the old handlers."""
    def note(signum: int, _frame: Any) -> None:
        STOPS.append(signal.Signals(signum).name)
    return {s: signal.signal(s, note) for s in (signal.SIGINT, signal.SIGTERM)}


def raise_on_stop_signals() -> None:
    """From here on SIGINT and SIGTERM raise KeyboardInterrupt naming the signal (a long
    computation with nothing to save stops at once); one already noted raises now."""
    def interrupt(signum: int, _frame: Any) -> None:
        raise KeyboardInterrupt(signal.Signals(signum).name)
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, interrupt)
    if STOPS:
        raise KeyboardInterrupt(STOPS[0])


def on_stop_signals(stop: Callable[[], None]) -> None:
    """SIGINT and SIGTERM call `stop` (the loop then ends and the node writes its files)."""
    def handler(_signum: int, _frame: Any) -> None:
        stop()
    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def ignore_stop_signals() -> None:
    """From here on SIGINT and SIGTERM are ignored: for a process whose files are written and
    which is about to exit. CPython puts its own handlers back to SIG_DFL while it finalizes,
    so a stop arriving then (a launcher stopping a node that had just stopped by itself) would
    otherwise end a finished process with -15 instead of its exit code."""
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, signal.SIG_IGN)


LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")


def setup_logging(level: str = "WARNING") -> None:
    """The stdlib's logging on stderr at `level` (`--log-level` of `hil` and of each node)."""
    logging.basicConfig(level=level, stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s: %(message)s")
