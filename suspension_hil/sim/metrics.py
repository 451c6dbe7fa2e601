"""Ride comfort, suspension, tyre and force metrics of a run, and the paper's SSE/MAE/MSE.

Wk is the ISO 2631-1 frequency weighting for vertical whole-body vibration: band limits
(high-pass 0.4 Hz, low-pass 100 Hz, Q = 1/sqrt 2), a-v transition (f3 = f4 = 12.5 Hz,
Q4 = 0.63) and upward step (f5 = 2.37 Hz, f6 = 3.35 Hz, Q5 = Q6 = 0.91), realised digitally by
the bilinear transform with the band-limit poles prewarped.
"""
from __future__ import annotations

import numpy as np
from scipy import signal

WK = dict(f1=0.4, f2=100.0, f3=12.5, f4=12.5, q4=0.63, f5=2.37, q5=0.91, f6=3.35, q6=0.91)


def wk_analog() -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator of Wk(s) as polynomials in s."""
    w = {k: 2 * np.pi * v for k, v in WK.items() if k.startswith("f")}
    q1 = q2 = 1 / np.sqrt(2)
    hh = ([1, 0, 0], [1, w["f1"] / q1, w["f1"] ** 2])
    hl = ([w["f2"] ** 2], [1, w["f2"] / q2, w["f2"] ** 2])
    ht = ([1 / w["f3"], 1], [1 / w["f4"] ** 2, 1 / (WK["q4"] * w["f4"]), 1])
    # Upward step with unit gain at high frequency: ISO 2631-1 Table 3 gives 0.482 at 1 Hz.
    hs = ([1, w["f5"] / WK["q5"], w["f5"] ** 2], [1, w["f6"] / WK["q6"], w["f6"] ** 2])
    num, den = np.array([1.0]), np.array([1.0])
    for b, a in (hh, hl, ht, hs):
        num, den = np.polymul(num, b), np.polymul(den, a)
    return num, den


def wk_gain(f_hz: np.ndarray) -> np.ndarray:
    """|Wk| at the frequencies `f_hz` (analog)."""
    num, den = wk_analog()
    _, h = signal.freqs(num, den, worN=2 * np.pi * np.asarray(f_hz))
    return np.abs(h)


def wk_filter(acc: np.ndarray, fs: float) -> np.ndarray:
    """Wk-weighted acceleration, digital filter at sample rate fs."""
    num, den = wk_analog()
    z, p, k = signal.tf2zpk(num, den)
    zd, pd, kd = signal.bilinear_zpk(z, p, k, fs)
    return signal.sosfilt(signal.zpk2sos(zd, pd, kd), acc)


def rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def physical_metrics(trace, rate_hz: float) -> dict[str, float]:
    """The metrics table of every run (SI units: m/s^2, m, N; ratios plain)."""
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
        "tyre_load_ratio_max": float(np.max(trace.tyre_load_ratio)),
        "force_rms": rms(trace.force),
        "force_peak": float(np.max(np.abs(trace.force))),
        "kf_rmse_body_vel": rms(kf_error) if kf_error.size else float("nan"),
    }


def error_criteria(error: np.ndarray) -> dict[str, float]:
    """The paper's Table 3 criteria of one error signal: SSE, MAE, MSE (and N)."""
    e = np.asarray(error, float)
    return {"SSE": float(np.sum(e ** 2)), "MAE": float(np.mean(np.abs(e))),
            "MSE": float(np.mean(e ** 2)), "N": int(e.size)}
