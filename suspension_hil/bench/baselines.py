"""What a user would use instead, measured beside the project in the same run.

- The closed loop of python-control (`forced_response` of the discrete interconnection),
  scipy's `dlsim` and, for the passive plant, scipy's `lsim` of the continuous model with the
  road velocity held over each step, against `hil sim` on the same road with ideal sensors and
  actuator (no noise, 32-bit ADCs, no limits) so that all compute the same trajectories:
  passive: the plant alone; LQR: plant + steady-state KF + gain + one-step command delay,
  which is exactly what `Controller.step` and `Plant.cycle` do, written as one LTI system.
- A plain UDP socket ping-pong between two processes on loopback: the floor of any Python
  transport here.
- A plain `time.sleep` loop: what the project's periodic loop is compared with.
"""
from __future__ import annotations

import socket
import subprocess
import sys
import time

import numpy as np

from controller_rt.controller import build_controller
from plant_rt.plant import Plant
from plant_rt.sensors import SensorConfig
from suspension_hil.scenario import resolve
from suspension_hil.sim.lockstep import simulate

IDEAL_CHANNEL = {"noise_std": 0.0, "bits": 32}
IDEAL_ACTUATOR = {"force_limit_n": 1e9, "rate_limit_n_per_s": 1e15, "lag_s": 0.0}


def ideal_scenario(law: str, duration_s: float, seed: int = 1):
    """ISO C road, 1 kHz; sensors and actuator that add nothing a linear model lacks. The
    filter keeps the gain it has with the real sensors (their noise sets R)."""
    std = [c.variance ** 0.5 for c in SensorConfig().channels()]
    return resolve({"run": {"duration_s": duration_s, "seed": seed},
                    "plant": {"road": "iso8608:C", "rate_hz": 1000.0,
                              "sensors": {"body_acc": IDEAL_CHANNEL,
                                          "susp_travel": IDEAL_CHANNEL,
                                          "tyre_defl": IDEAL_CHANNEL},
                              "actuator": IDEAL_ACTUATOR},
                    "controller": {"law": law, "force_limit_n": 1e9,
                                   "kalman": {"measurement_std": std}}})


def road_velocity(s) -> tuple[np.ndarray, Plant]:
    """The road velocity the plant integrates, per step, and that plant."""
    plant = Plant(s.plant, s.run.seed, s.steps)
    return plant.road_velocity[: s.steps], plant


def closed_loop_matrices(s):
    """(A, B) of z[k+1] = A z[k] + B v[k], z = [x, x_prior, u], for passive or LQR."""
    _, plant = road_velocity(s)
    m = plant.car.model
    Ad, Bd, Ed = m.Ad, m.Bd.reshape(4, 1), m.Ed.reshape(4, 1)
    ctrl = build_controller(s.controller)
    if s.controller.law == "passive":
        return Ad, Ed, 4
    L, C, K = ctrl.kf.K, ctrl.kf.model.C, ctrl.law.K.reshape(1, 4)
    Akf = ctrl.kf.model.Ad
    A = np.zeros((9, 9))
    A[:4, :4], A[:4, 8:9] = Ad, Bd                              # plant, command acting
    # x_post = x_prior + L C (x - x_prior); x_prior' = Akf x_post + Bd u
    A[4:8, :4] = Akf @ L @ C
    A[4:8, 4:8] = Akf @ (np.eye(4) - L @ C)
    A[4:8, 8:9] = ctrl.kf.model.Bd.reshape(4, 1)
    A[8:9, :] = -K @ A[4:8, :]                                  # u' = -K x_prior'
    B = np.zeros((9, 1))
    B[:4] = Ed
    return A, B, 9


def baseline_trajectories(s) -> dict[str, tuple[np.ndarray, float]]:
    """Plant states (N, 4) from `hil sim`, python-control and scipy, with wall seconds each."""
    import control as ct
    from scipy import signal
    v, plant = road_velocity(s)
    n = len(v)
    out = {}
    t0 = time.perf_counter()
    out["hil_sim"] = (simulate(s).x, time.perf_counter() - t0)
    A, B, nz = closed_loop_matrices(s)
    C, D = np.eye(nz), np.zeros((nz, 1))
    dt = 1.0 / s.plant.rate_hz
    sysd = ct.ss(A, B, C, D, dt)
    t0 = time.perf_counter()
    res = ct.forced_response(sysd, T=np.arange(n) * dt, U=v)
    out["python_control"] = (np.asarray(res.states).T[:, :4], time.perf_counter() - t0)
    t0 = time.perf_counter()
    _, _, xs = signal.dlsim((A, B, C, D, dt), v.reshape(-1, 1))
    out["scipy_dlsim"] = (xs[:, :4], time.perf_counter() - t0)
    if s.controller.law == "passive":          # the continuous plant, road velocity held (ZOH)
        cm = plant.car.ss
        t0 = time.perf_counter()
        _, _, xc = signal.lsim((cm.A, cm.B1.reshape(4, 1), np.eye(4), np.zeros((4, 1))),
                               v, np.arange(n) * dt, interp=False)
        out["scipy_lsim"] = (xc, time.perf_counter() - t0)
    return out


def paced(n: int, rate_hz: float):
    """Yield 0..n-1, each at its due time on a `rate_hz` grid (sleep, then a short spin)."""
    period, due = 1.0 / rate_hz, time.perf_counter()
    for i in range(n):
        due += period
        while time.perf_counter() < due:
            time.sleep(max(due - time.perf_counter() - 2e-4, 0))
        yield i


# -- a plain UDP ping-pong ---------------------------------------------------------------------

_ECHO = """
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.1", 0))
print(s.getsockname()[1], flush=True)
s.settimeout(10)
while True:
    try:
        data, addr = s.recvfrom(64)
    except socket.timeout:
        break
    if data == b"stop":
        break
    s.sendto(data, addr)
"""


def udp_ping_pong_us(n: int, rate_hz: float = 1000.0) -> np.ndarray:
    """Round trips (µs) of 8-byte datagrams to an echo process on 127.0.0.1, at `rate_hz`."""
    proc = subprocess.Popen([sys.executable, "-c", _ECHO], stdout=subprocess.PIPE, text=True)
    try:
        port = int(proc.stdout.readline())
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.settimeout(1.0)
        rtt = np.full(n, np.nan)
        for i in paced(n, rate_hz):
            t0 = time.perf_counter()
            s.sendto(b"12345678", ("127.0.0.1", port))
            try:
                s.recvfrom(64)
                rtt[i] = (time.perf_counter() - t0) * 1e6
            except socket.timeout:
                pass
        s.sendto(b"stop", ("127.0.0.1", port))
        s.close()
    finally:
        proc.wait(15)
    return rtt[np.isfinite(rtt)]


def sleep_loop_lateness_us(n: int, period_s: float = 0.001) -> np.ndarray:
    """Wake-up lateness of the loop most scripts write: `time.sleep(next - now)`."""
    late = np.empty(n)
    due = time.perf_counter() + period_s
    for i in range(n):
        time.sleep(max(due - time.perf_counter(), 0))
        late[i] = (time.perf_counter() - due) * 1e6
        due += period_s
    return late
