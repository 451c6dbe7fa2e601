"""An example plugin law for suspension-hil: skyhook on the body and groundhook on the wheel.

    F = -c_sky * body_vel + c_ground * wheel_vel

Installed (`pip install examples/groundhook-law`), it is the controller `groundhook` in
`hil sim`, `hil rig` and the controller node. `[controller.options]` sets `c_sky` and
`c_ground` (N s/m). It imports nothing of suspension-hil: the protocol is `reset()`,
`step(x, innovation) -> force` and, optionally, `sigma`, `k_hat` and named `signals` for the
traces.
"""
import math

BODY_VEL, WHEEL_VEL = 1, 3          # in the estimate x: susp_travel, body_vel, tyre_defl, wheel_vel


class Groundhook:
    def __init__(self, c_sky: float, c_ground: float):
        if not (c_sky >= 0 and c_ground >= 0):
            raise ValueError(f"c_sky and c_ground must be >= 0, got {c_sky}, {c_ground}")
        self.c_sky, self.c_ground = c_sky, c_ground
        self.sigma = math.nan       # shown as /control sigma: the body velocity it damps
        self.k_hat = c_sky          # shown as /control k_hat
        # its own named signals: trace columns law_sky_n and law_ground_n, /control/law
        self.signals = {"sky_n": 0.0, "ground_n": 0.0}

    def reset(self) -> None:
        self.sigma = math.nan
        self.signals.update(sky_n=0.0, ground_n=0.0)

    def step(self, x, innovation) -> float:
        self.sigma = float(x[BODY_VEL])
        sky, ground = -self.c_sky * x[BODY_VEL], self.c_ground * x[WHEEL_VEL]
        self.signals.update(sky_n=sky, ground_n=ground)
        return sky + ground


def make(context):
    options = dict(context.options)
    return Groundhook(float(options.get("c_sky", 2500.0)), float(options.get("c_ground", 300.0)))
