"""The lifecycle every node reports, why a node stopped, and what that means as an exit code.

Modes go on the bus (CmdMode, PlantMode, CtrlMode); a stop reason goes into the node's report
and picks its exit code from one table, so callers branch on the enum, never on words.
"""
from __future__ import annotations

import logging
import signal
import sys
from enum import IntEnum, StrEnum
from typing import Callable


class Mode(IntEnum):
    """Lifecycle of a node, sent in its frames (CmdMode, PlantMode, CtrlMode)."""
    CONFIGURE = 0
    WAIT = 1
    ACTIVE = 2
    DEGRADED = 3
    STOPPED = 4


class StopReason(StrEnum):
    """Why a node's run ended (the value is what its report says)."""
    END_OF_RUN = "end of run"
    SIGNAL = "signal"
    PEER_NEVER_APPEARED = "peer never appeared"
    PEER_STOPPED = "peer stopped"
    PEER_SILENT = "peer silent"
    HALTED = "overruns in a row"


EXIT_OK, EXIT_BAD_INPUT, EXIT_NO_PEER, EXIT_HALTED, EXIT_UNWRITTEN = 0, 2, 3, 4, 5
EXIT_CODES = {StopReason.END_OF_RUN: EXIT_OK, StopReason.SIGNAL: EXIT_OK,
              StopReason.PEER_STOPPED: EXIT_OK, StopReason.PEER_SILENT: EXIT_OK,
              StopReason.PEER_NEVER_APPEARED: EXIT_NO_PEER, StopReason.HALTED: EXIT_HALTED}


def on_stop_signals(stop: Callable[[], None]) -> None:
    """SIGINT and SIGTERM call `stop` (the loop then ends and the node writes its files)."""
    def handler(_signum, _frame):
        stop()
    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")


def setup_logging(level: str = "WARNING") -> None:
    """The stdlib's logging on stderr at `level` (`--log-level` of `hil` and of each node)."""
    logging.basicConfig(level=level, stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s: %(message)s")
