"""Ride comfort, suspension, tyre and force metrics of a run, and the paper's SSE/MAE/MSE.

Wk is the ISO 2631-1 frequency weighting for vertical whole-body vibration: band limits
(high-pass 0.4 Hz, low-pass 100 Hz, Q = 1/sqrt 2), a-v transition (f3 = f4 = 12.5 Hz,
Q4 = 0.63) and upward step (f5 = 2.37 Hz, f6 = 3.35 Hz, Q5 = Q6 = 0.91). Digitally, each of
the four sections goes through the bilinear transform prewarped at its own natural frequency
(f1, f2, f4 and sqrt(f5 f6)), so each corner sits where the standard puts it. Against the
analog Wk from 0.1 to 50 Hz (tests/test_metrics.py) that is within 0.05 dB at 1 kHz, 0.19 dB
at 500 Hz, 1 dB at 250 Hz and 2.4 dB at 200 Hz: below about 500 Hz the 100 Hz band limit
nears Nyquist and no bilinear section can hold it. Up to 20 Hz, where ride comfort lives, it
stays within 0.006 dB at 1 kHz, 0.03 dB at 500 Hz, 0.17 dB at 200 Hz and 0.8 dB at 100 Hz.

Tyre load: `tyre_load_ratio_rms` and `_max` are the RMS and peak of |dF| / F_static (both
signs), `tyre_unloading_max` the largest unloading (-dF / F_static; at 1 the wheel leaves the
road: the unilateral tyre stops there, the paper's linear one goes past it, into a state no
tyre can be in) and `tyre_liftoff_fraction` the share of samples with the wheel off the road.
Lift-off: `tyre_liftoff_events` counts the times the wheel left the road, `tyre_liftoff_time_s`
the time it spent off it and `tyre_liftoff_longest_s` its longest flight;
`tyre_liftoff_events_per_km` and `tyre_liftoff_s_per_km` are the first two per km driven at the
scenario's speed (a 20 s and a 60 s run of one road then give comparable figures).
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from suspension_hil.designs import cached
from suspension_hil.kernel import compiled_with_runtime

WK = dict(f1=0.4, f2=100.0, f3=12.5, f4=12.5, q4=0.63, f5=2.37, q5=0.91, f6=3.35, q6=0.91)


def wk_sections() -> list[tuple[list, list, float]]:
    """The four analog sections of Wk(s): (numerator, denominator, natural frequency rad/s)."""
    w = {k: 2 * np.pi * v for k, v in WK.items() if k.startswith("f")}
    q1 = q2 = 1 / np.sqrt(2)
    return [([1, 0, 0], [1, w["f1"] / q1, w["f1"] ** 2], w["f1"]),            # high-pass
            ([w["f2"] ** 2], [1, w["f2"] / q2, w["f2"] ** 2], w["f2"]),         # low-pass
            ([1 / w["f3"], 1], [1 / w["f4"] ** 2, 1 / (WK["q4"] * w["f4"]), 1], w["f4"]),
            # upward step with unit gain at high frequency (Table 3: 0.482 at 1 Hz)
            ([1, w["f5"] / WK["q5"], w["f5"] ** 2], [1, w["f6"] / WK["q6"], w["f6"] ** 2],
             float(np.sqrt(w["f5"] * w["f6"])))]


def wk_analog() -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator of Wk(s) as polynomials in s."""
    num, den = np.array([1.0]), np.array([1.0])
    for b, a, _ in wk_sections():
        num, den = np.polymul(num, b), np.polymul(den, a)
    return num, den


@cached
def wk_sos(fs: float) -> np.ndarray:
    """Second-order sections of the digital Wk at sample rate `fs`, each section prewarped at
    its natural frequency (s = w0 / tan(w0 / 2fs) (z - 1)/(z + 1)) where that lies below
    0.45 fs; a corner nearer Nyquist (the 100 Hz band limit at low rates) is mapped plainly."""
    from scipy import signal
    sos = []
    for b, a, w0 in wk_sections():
        z, p, k = signal.tf2zpk(b, a)
        fs_warped = w0 / (2 * np.tan(w0 / (2 * fs))) if w0 < 0.9 * np.pi * fs else fs
        sos.append(signal.zpk2sos(*signal.bilinear_zpk(z, p, k, fs_warped))[0])
    return np.array(sos)


@lru_cache(maxsize=16)
def _wk_sos_cached(fs: float) -> np.ndarray:
    return wk_sos(float(fs))             # one design per rate and process (and on disk)


def wk_gain(f_hz: np.ndarray) -> np.ndarray:
    """|Wk| at the frequencies `f_hz` (analog)."""
    from scipy import signal
    num, den = wk_analog()
    _, h = signal.freqs(num, den, worN=2 * np.pi * np.asarray(f_hz))
    return np.abs(h)


@compiled_with_runtime
def sosfilt(sos: np.ndarray, x: np.ndarray) -> np.ndarray:
    """scipy.signal.sosfilt's direct form II transposed, operation for operation (so equal to
    it bit for bit), from rest: without importing scipy.signal (0.5 s of a short `hil sim`)."""
    y = np.empty_like(x)
    zi = np.zeros((sos.shape[0], 2))
    for n in range(x.shape[0]):
        x_n = x[n]
        for s in range(sos.shape[0]):
            x_cur = sos[s, 0] * x_n + zi[s, 0]
            zi[s, 0] = sos[s, 1] * x_n - sos[s, 4] * x_cur + zi[s, 1]
            zi[s, 1] = sos[s, 2] * x_n - sos[s, 5] * x_cur
            x_n = x_cur
        y[n] = x_n
    return y


def wk_filter(acc: np.ndarray, fs: float) -> np.ndarray:
    """Wk-weighted acceleration, digital filter at sample rate fs."""
    return sosfilt(_wk_sos_cached(fs), np.ascontiguousarray(acc, dtype=float))  # type: ignore[no-any-return]


def rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def scenario_metrics(trace, scenario) -> dict[str, float]:
    """physical_metrics of a run of `scenario` (its rate, and its speed: with a speed profile
    the mean speed over the run, the distance driven over the time)."""
    plant = scenario.plant
    speed = plant.speed_kmh
    if plant.varying_speed:
        from plant_rt.speed import distance_m
        n, dt = scenario.steps, 1.0 / plant.rate_hz      # a batch's records have no time
        t = np.arange(n + 1) * dt
        speed = distance_m(plant.speeds_kmh(t, scenario.steps * dt), dt)[-1] / (n * dt) * 3.6
    return physical_metrics(trace, plant.rate_hz, speed)


def physical_metrics(trace, rate_hz: float, speed_kmh: float) -> dict[str, float]:
    """The metrics table of every run (SI units: m/s^2, m, N; ratios plain). Lift-off is also
    per km driven at `speed_kmh`: unlike counts and seconds, a rate does not grow with the
    run's length, so runs of any length compare."""
    acc = trace.y_true[:, 0]
    travel = trace.x[:, 0]
    kf_error = trace.x_hat[:, 1] - trace.x[:, 1]
    kf_error = kf_error[np.isfinite(kf_error)]     # a rig run has no estimate where lost
    return {
        "body_acc_rms": rms(acc),
        "body_acc_peak": float(np.max(np.abs(acc))),
        "body_acc_wk_rms": rms(wk_filter(acc, rate_hz)),
        "susp_travel_max": float(np.max(np.abs(travel))),
        "susp_travel_rms": rms(travel),
        "tyre_load_ratio_rms": rms(trace.tyre_load_ratio),
        "tyre_load_ratio_max": float(np.max(np.abs(trace.tyre_load_ratio))),
        "tyre_unloading_max": float(np.max(-trace.tyre_load_ratio)),
        "tyre_liftoff_fraction": float(np.mean(trace.tyre_load_ratio <= -1.0)),
        **liftoff(trace.tyre_load_ratio, rate_hz, speed_kmh),
        "force_rms": rms(trace.force),
        "force_peak": float(np.max(np.abs(trace.force))),
        "kf_rmse_body_vel": rms(kf_error) if kf_error.size else float("nan"),
    }


def liftoff(tyre_load_ratio: np.ndarray, rate_hz: float, speed_kmh: float) -> dict[str, float]:
    """The wheel's flights: how often it left the road, for how long in all and at most, and
    the first two per km driven."""
    off = np.asarray(tyre_load_ratio) <= -1.0
    edges = np.diff(np.concatenate(([0], off.astype(np.int8), [0])))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    longest = int((ends - starts).max()) if starts.size else 0
    km = off.size / rate_hz * speed_kmh / 3600.0
    return {"tyre_liftoff_events": float(starts.size),
            "tyre_liftoff_time_s": float(off.sum()) / rate_hz,
            "tyre_liftoff_longest_s": longest / rate_hz,
            "tyre_liftoff_events_per_km": float(starts.size) / km if km else float("nan"),
            "tyre_liftoff_s_per_km": float(off.sum()) / rate_hz / km if km else float("nan")}


def error_criteria(error: np.ndarray) -> dict[str, float]:
    """The paper's Table 3 criteria of one error signal: SSE, MAE, MSE (and N)."""
    e = np.asarray(error, float)
    return {"SSE": float(np.sum(e ** 2)), "MAE": float(np.mean(np.abs(e))),
            "MSE": float(np.mean(e ** 2)), "N": int(e.size)}
