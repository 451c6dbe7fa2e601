"""One run's per-step signals, however it was made: the lockstep simulation, the linked one
(both nodes), or a rig run's merged records."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from suspension_hil.signals import (ESTIMATE_COLUMNS, MEASURED_COLUMNS, STATE_COLUMNS,
                                    TRUE_OUTPUT_COLUMNS)


@dataclass
class Trace:
    """Per-step signals of one run, SI units; `t` in s."""

    t: np.ndarray
    road: np.ndarray          # zr, m
    x: np.ndarray             # true state (N, 4)
    y_true: np.ndarray        # true outputs (N, 3): body acc, travel, tyre defl
    y_meas: np.ndarray        # what the sensors read (N, 3)
    x_hat: np.ndarray         # Kalman estimate x[k|k] (N, 4)
    force_cmd: np.ndarray     # command computed from y[k], N (acts from k+1)
    force: np.ndarray         # force applied during step k, N
    sigma: np.ndarray         # sliding variable (NaN for laws without)
    k_hat: np.ndarray         # adaptive gain (NaN for laws without)
    tyre_load_ratio: np.ndarray   # signed dF / F_static (vehicle.model.tyre_load_ratio)
    law: dict = field(default_factory=dict)   # a plugin law's own signals: column -> array

    def columns(self) -> dict[str, np.ndarray]:
        """Flat named columns (suspension_hil.signals) for the run folder's trace file."""
        cols = {"t": self.t, "road": self.road, "force_cmd": self.force_cmd,
                "force": self.force, "sigma": self.sigma, "k_hat": self.k_hat,
                "tyre_load_ratio": self.tyre_load_ratio, **self.law}
        for names, block in ((STATE_COLUMNS, self.x), (ESTIMATE_COLUMNS, self.x_hat),
                             (TRUE_OUTPUT_COLUMNS, self.y_true), (MEASURED_COLUMNS, self.y_meas)):
            cols.update({name: block[:, i] for i, name in enumerate(names)})
        return cols
