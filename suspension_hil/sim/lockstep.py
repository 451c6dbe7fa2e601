"""Offline lockstep simulation: plant and controller stepped in turn, no bus, no clock.

Deterministic for a scenario (seeded road and noise) and as fast as the machine allows. The
command computed from y[k] acts from cycle k+1, as it will over the bus.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller_rt.controller import build_controller
from plant_rt.plant import Plant
from suspension_hil.scenario import Scenario


@dataclass
class Trace:
    """Per-step signals of one run, SI units; `t` in s."""

    t: np.ndarray
    road: np.ndarray          # zr, m
    x: np.ndarray             # true state (N, 4)
    y_true: np.ndarray        # true outputs (N, 3): body acc, travel, tyre defl
    y_meas: np.ndarray        # what the sensors read (N, 3)
    x_hat: np.ndarray         # Kalman estimate x[k|k] (N, 4)
    force_cmd: np.ndarray     # command computed at step k, N
    force: np.ndarray         # force applied during step k, N
    sigma: np.ndarray         # sliding variable (NaN for laws without)
    k_hat: np.ndarray         # adaptive gain (NaN for laws without)
    tyre_load_ratio: np.ndarray

    def columns(self) -> dict[str, np.ndarray]:
        """Flat named columns for the run folder's trace file."""
        cols = {"t": self.t, "road": self.road, "force_cmd": self.force_cmd,
                "force": self.force, "sigma": self.sigma, "k_hat": self.k_hat,
                "tyre_load_ratio": self.tyre_load_ratio}
        for i, name in enumerate(("susp_travel", "body_vel", "tyre_defl", "wheel_vel")):
            cols[f"x_{name}"] = self.x[:, i]
            cols[f"xhat_{name}"] = self.x_hat[:, i]
        for i, name in enumerate(("body_acc", "susp_travel", "tyre_defl")):
            cols[f"y_{name}"] = self.y_true[:, i]
            cols[f"meas_{name}"] = self.y_meas[:, i]
        return cols


def simulate(s: Scenario) -> Trace:
    n = s.steps
    plant = Plant(s.plant, s.run.seed, n)
    ctrl = build_controller(s.controller)
    law = ctrl.law
    # Appending to lists and stacking once is cheaper than writing rows into arrays.
    x, y_true, y_meas, x_hat, cmd, force, sigma, k_hat = ([] for _ in range(8))
    command = 0.0
    for _ in range(n):
        y = plant.cycle(command)
        command = ctrl.step(y)
        x.append(plant.state)
        y_true.append(plant.y_true)
        y_meas.append(y)
        x_hat.append(ctrl.estimate)
        cmd.append(command)
        force.append(plant.force)
        sigma.append(law.sigma)
        k_hat.append(law.k_hat)
    x = np.array(x)
    t = np.arange(n) / s.plant.rate_hz
    return Trace(t, plant.road[:n], x, np.array(y_true), np.array(y_meas), np.array(x_hat),
                 np.array(cmd), np.array(force), np.array(sigma), np.array(k_hat),
                 plant.tyre_load_ratio(x[:, 2]))
