"""`hil reproduce`: every preset on the paper's bump and on an ISO 8608 road, each family's
comfort/road-holding front on ISO 8608 B, C and D, and report.md.

Nothing in the report is typed in by hand except the paper's own printed numbers (Table 3,
the LQR gains) and the list of the paper's gaps; every figure of ours comes from the runs.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from controller_rt import design
from controller_rt.builtin_laws import PAPER_ALPHA1
from controller_rt.controller import FEEDBACK_LAWS as LAWS
from suspension_hil.reports import fronts, plots
from suspension_hil.seeds import HELD_OUT_SEEDS
from suspension_hil.sim.metrics import error_criteria, scenario_metrics
from suspension_hil.runtime.record import write_json, write_text
from suspension_hil.scenario import Scenario, resolve
from suspension_hil.sim.lockstep import simulate
from suspension_hil.vehicle.model import continuous_model

PAPER_TABLE3 = {"lqr": (7.5310, 0.0819, 9.9410e-4), "passive": (6.5891, 0.0610, 5.9982e-4),
                "fapismc-paper": (1.5043, 0.0147, 0.9901e-4)}

ROADS = {"bump": ("bump", 3.0), "iso": ("iso8608:C", 10.0)}

METRIC_COLUMNS = (("body_acc_rms", "acc RMS m/s²"), ("body_acc_peak", "acc peak m/s²"),
                  ("body_acc_wk_rms", "Wk acc RMS m/s²"), ("susp_travel_max", "travel max m"),
                  ("susp_travel_rms", "travel RMS m"), ("tyre_load_ratio_rms", "tyre load RMS"),
                  ("tyre_load_ratio_max", "tyre load max"),
                  ("tyre_unloading_max", "unloading max"),
                  ("tyre_liftoff_fraction", "share off the road"), ("force_rms", "force RMS N"),
                  ("force_peak", "force peak N"))

GAPS = """\
1. **B is garbled in print.** From eq (1): B = [0, 1/ms, 0, −1/mu]ᵀ and B1 = [0, 0, −1, ct/mu]ᵀ.
2. **Table 2 omits ct.** We use ct = 0 (it is a parameter); with it the quoted LQR gains are
   reproduced.
3. **y1 is body acceleration, not body velocity as labelled in eq (4):** C's first row equals A's
   second row and D = [1/ms, 0, 0]ᵀ. The sensor model measures acceleration.
4. **The LQR gain k4 has the wrong sign.** `control.lqr(A, B, 1e4·I, 1e-4)` gives
   {lqr_gain}; the printed {printed} puts closed-loop poles at {printed_poles} (unstable).
   The `lqr` preset uses the computed gain.
5. **Eq (19) needs α1·L·C·x, which is not measurable.** We use the measured y − D·u instead
   (`fapismc-paper`, with L the continuous Kalman gain of eqs 11–12). That injects the
   measurement noise α1·L·v straight into the force, scaled by (α1·B)⁻¹ ≈ {inv_a1b:.0f}: the
   robustness argument of eq (20), which assumes k ≥ |η + σα1Lv|, then needs k to cover noise
   amplified by that factor.
6. **The KF's G, Q and R are not given** (and eq (12) means G·Q·Gᵀ). G = B1 with w the road
   velocity, white for an ISO 8608 road of waviness 2 with intensity 2π²n0²Gd(n0)V (design road
   class C at 50 km/h), plus 50 N of unmodelled force; R = noise² + lsb²/12 of each sensor;
   discretised with Van Loan's method for the controller rate; steady-state gain.
7. **γ and k̂(0) are not given, and k̂' = |σ|/γ only grows.** Paper preset: γ = 1, k̂(0) = 0.05
   (chosen so k̂ changes by O(1) over a 10 s run). Measured here: k̂ went from 0.05 to
   {khat_iso:.3g} on the ISO road and to {khat_bump:.3g} on the bump, and keeps growing.
   `--adaptation bounded` adds a dead zone, leakage to k̂(0) and a cap.
8. **The fuzzy term** (three sets on σ, singletons {{−W, 0, W}}, centroid) is implemented as
   written and equals −W·sat(σ/Φ) (a test checks it).
9. **The bump's timing is misprinted:** it runs for 0.5 ≤ t ≤ 0.5 + L/V (the printed upper bound
   L/V = 0.18 s precedes the start). A = 0.1 m, L = 2.5 m, V = 50 km/h.
10. **The random road is not given** (a measured "rough country road"). We use ISO 8608 class C
    at 50 km/h, seeded (seed {seed}).
11. **Table 3 names no signal and cannot be right as printed:** MAE exceeds √MSE in every column
    (e.g. LQR: MAE 0.0819 > √9.941e-4 = 0.0315), which no single signal allows, since the RMS
    of a signal is never below its mean absolute value; and SSE/MSE, the sample count, differs
    per column ({paper_n}). Our SSE/MAE/MSE below are on a named signal.
12. **No actuator limits, sample rate or delay are given.** We use ±3000 N, 200 kN/s, 1 kHz and
    the one-sample command delay a CAN round trip has.
13. **The tyre is linear** (eq (1): kt (zu − zr) both ways), so it pulls a wheel whose load is
    gone back onto the road. This report, its fronts included, keeps the paper's tyre
    (`tyre_contact = "linear"`); every figure past unloading 1 is therefore a state no tyre can
    be in. `tyre_contact = "unilateral"` gives the tyre that pushes and never pulls.
"""


def _scenario(road: str, duration: float, seed: int, law: str, ms_scale: float = 1.0) -> Scenario:
    return resolve({"run": {"duration_s": duration, "seed": seed},
                    "plant": {"road": road, "sprung_mass_scale": ms_scale,
                              "tyre_contact": "linear"},       # the paper's tyre (gap 13)
                    "controller": {"law": law}})


def _table(rows: dict[str, dict], columns=METRIC_COLUMNS) -> str:
    head = "| controller | " + " | ".join(c[1] for c in columns) + " |"
    sep = "|---" * (len(columns) + 1) + "|"
    lines = [head, sep]
    for name, m in rows.items():
        lines.append(f"| {name} | " + " | ".join(f"{m[c[0]]:.4g}" for c in columns) + " |")
    return "\n".join(lines)


def _findings(traces: dict, metrics: dict, limit: float, phi: float) -> list[str]:
    """Sentences computed from the runs, so the report says what the numbers say."""
    out = []
    for key, title in (("bump", "bump"), ("iso", "ISO 8608 C road")):
        m = metrics[key]
        best = min(m, key=lambda law: m[law]["body_acc_wk_rms"])
        ref = m["passive"]["body_acc_wk_rms"]
        ranking = ", ".join(f"{law} {100 * (m[law]['body_acc_wk_rms'] / ref - 1):+.0f} %"
                            for law in m if law != "passive")
        out.append(f"- **{title}:** Wk-weighted RMS body acceleration against passive: "
                   f"{ranking}. Lowest: `{best}`.")
    for key, title in (("bump", "bump"), ("iso", "ISO road")):
        tr = traces[key]["fapismc-paper"]
        at_limit = 100 * float(np.mean(np.abs(tr.force_cmd) >= limit - 1e-9))
        flips = 100 * float(np.mean(np.sign(tr.force_cmd[1:]) != np.sign(tr.force_cmd[:-1])))
        inside = 100 * float(np.mean(np.abs(tr.sigma) < phi))
        out.append(f"- **fapismc-paper on the {title}:** its command sits at the ±{limit:g} N limit "
                   f"{at_limit:.0f} % of the steps and changes sign on {flips:.0f} % of them "
                   f"(chattering); σ is inside its boundary layer Φ = {phi:g} for {inside:.0f} % "
                   f"of the run; the Kalman estimate's body-velocity RMS error is "
                   f"{metrics[key]['fapismc-paper']['kf_rmse_body_vel']:.3g} m/s, because "
                   "the rate-limited actuator does not deliver the force the filter is told.")
    return out


def _road_runs(seed: int, quick: bool) -> tuple[dict, dict]:
    """Every law on the bump and the ISO road: traces and metrics by road and law."""
    traces: dict[str, dict] = {}
    metrics: dict[str, dict] = {}
    for key, (road, duration) in ROADS.items():
        duration = min(duration, 2.0) if quick else duration
        traces[key], metrics[key] = {}, {}
        for law in LAWS:
            s = _scenario(road, duration, seed, law)
            tr = simulate(s)
            traces[key][law] = tr
            metrics[key][law] = scenario_metrics(tr, s)
    return traces, metrics


def _target_runs(seed: int, quick: bool) -> dict:
    """The designed preset's target: ISO C at 50 km/h, nominal and with +30 % sprung mass."""
    target = {}
    dur = 2.0 if quick else 10.0
    for scale in (1.0, 1.3):
        for law in ("passive", "lqr-comfort", "fapismc-designed"):
            s = _scenario("iso8608:C", dur, seed, law, scale)
            target[f"{law} (ms×{scale:g})"] = scenario_metrics(simulate(s), s)
    return target


def _paper_figures(traces: dict, fig: Path) -> None:
    """The paper's figures 7-11 from our runs."""
    iso, bump = traces["iso"], traces["bump"]
    adaptive = ("fapismc-paper", "fapismc-designed")
    compared = ("passive", "lqr", "fapismc-paper", "fapismc-designed")
    plots.kf_vs_truth(iso["fapismc-paper"], fig / "fig7_kf_iso.png",
                      "Fig 7: KF estimate vs truth, fapismc-paper, ISO 8608 C")
    plots.kf_vs_truth(iso["fapismc-designed"], fig / "fig7b_kf_iso_designed.png",
                      "Fig 7b: KF estimate vs truth, fapismc-designed, ISO 8608 C")
    plots.adaptive_gain({k: iso[k] for k in adaptive}, fig / "fig8_gain_iso.png",
                        "Fig 8: adaptive gain, ISO 8608 C")
    plots.comparison({k: iso[k] for k in compared}, fig / "fig9_iso.png",
                     "Fig 9: controllers on ISO 8608 C, 50 km/h")
    plots.comparison({k: bump[k] for k in compared}, fig / "fig10_bump.png",
                     "Fig 10: controllers on the bump (A = 0.1 m, L = 2.5 m, 50 km/h)")
    plots.adaptive_gain({k: bump[k] for k in adaptive}, fig / "fig11_gain_bump.png",
                        "Fig 11: adaptive gain, bump")


def _criteria_lines(criteria: dict) -> list[str]:
    lines = [
        "## SSE / MAE / MSE beside the paper's Table 3",
        "",
        "Ours are on one named signal: **true body acceleration (m/s²)**, error = signal − 0 "
        "(the regulation target), every sample of the run. The paper does not say which signal "
        "its Table 3 measures, and its numbers cannot come from one signal (gap 11).",
        "",
        "| controller | paper SSE | paper MAE | paper MSE | bump SSE | bump MAE | bump MSE | "
        "ISO SSE | ISO MAE | ISO MSE |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for law in LAWS:
        p = PAPER_TABLE3.get(law)
        ptxt = " | ".join(f"{v:.4g}" for v in p) if p else "– | – | –"
        b, i = criteria["bump"][law], criteria["iso"][law]
        lines.append(f"| {law} | {ptxt} | {b['SSE']:.4g} | {b['MAE']:.4g} | {b['MSE']:.4g} | "
                     f"{i['SSE']:.4g} | {i['MAE']:.4g} | {i['MSE']:.4g} |")
    return lines


def _target_lines(target: dict) -> list[str]:
    p_wk = target["passive (ms×1)"]["body_acc_wk_rms"]
    p_wk13 = target["passive (ms×1.3)"]["body_acc_wk_rms"]
    lines = [
        "",
        "## The designed FAPISMC against its target",
        "",
        "Target: on ISO 8608 C at 50 km/h, Wk-weighted RMS body acceleration at least 40 % below "
        "passive, suspension travel within ±0.08 m, and the wheel on the road: its largest "
        "unloading (−ΔF/F_static) below 1; compared with "
        "`lqr-comfort` nominally and with the sprung mass +30 % (unknown to the controller).",
        "",
        _table(target), "",
        "| controller | Wk reduction vs passive (same mass) | travel within 0.08 m | "
        "unloading < 1 (wheel stays on the road) |",
        "|---|---|---|---|",
    ]
    for name, m in target.items():
        if name.startswith("passive"):
            continue
        ref = p_wk if "ms×1)" in name else p_wk13
        lines.append(f"| {name} | {100 * (1 - m['body_acc_wk_rms'] / ref):.1f} % | "
                     f"{'yes' if m['susp_travel_max'] <= 0.08 else 'no'} | "
                     f"{'yes' if m['tyre_unloading_max'] < 1 else 'no'} |")
    return lines


def _gaps(traces: dict, base: Scenario, seed: int) -> str:
    """The gaps text with the figures our runs and designs give."""
    iso, bump = traces["iso"], traces["bump"]
    ss = continuous_model(base.controller.params)
    k = design.paper_lqr_gain(ss)
    printed = np.array(design.PAPER_PRINTED_GAIN)
    poles = np.linalg.eigvals(ss.A - np.outer(ss.B, printed))
    inv_a1b = 1.0 / float(np.array(PAPER_ALPHA1) @ ss.B)
    paper_n = ", ".join(f"{n}: {sse / mse:.0f}" for n, (sse, _, mse) in PAPER_TABLE3.items())
    return GAPS.format(
        lqr_gain="[" + ", ".join(f"{v:.0f}" for v in k) + "]",
        printed="[" + ", ".join(f"{v:.0f}" for v in printed) + "]",
        printed_poles=", ".join(f"{p.real:.1f}{p.imag:+.1f}j" for p in poles if p.real > 0),
        inv_a1b=inv_a1b, khat_iso=iso["fapismc-paper"].k_hat[-1],
        khat_bump=bump["fapismc-paper"].k_hat[-1], seed=seed, paper_n=paper_n)


def reproduce(out: Path, seed: int = 1, quick: bool = False) -> Path:
    out = Path(out)
    fig = out / "figures"
    fig.mkdir(parents=True, exist_ok=True)
    traces, metrics = _road_runs(seed, quick)
    target = _target_runs(seed, quick)
    _paper_figures(traces, fig)
    criteria = {key: {law: error_criteria(traces[key][law].y_true[:, 0]) for law in LAWS}
                for key in traces}
    base = _scenario("bump", 1.0, seed, "lqr")
    lines = [
        "# Reproduction of Zare et al. (2019), FAPISMC for a quarter-car active suspension",
        "",
        f"Generated by `hil reproduce --out {out}{' --quick' if quick else ''}` (seed {seed}); "
        "offline lockstep simulation at 1 kHz with sensor noise, ADC quantization, ±3000 N "
        "actuator and a one-sample command delay. Every number below comes from these runs.",
        "",
        f"## Bump road ({ROADS['bump'][0]}, 50 km/h, {traces['bump']['passive'].t[-1] + 0.001:g} s)",
        "", _table(metrics["bump"]), "",
        f"## Random road (ISO 8608 class C, 50 km/h, {traces['iso']['passive'].t[-1] + 0.001:g} s)",
        "", _table(metrics["iso"]), ""]
    lines += _criteria_lines(criteria) + _target_lines(target)
    # held-out seeds (suspension_hil.seeds): the preview laws' tyre weight was tuned on 1-5
    front_seeds, front_s = ((11,), 2.0) if quick else (HELD_OUT_SEEDS, 15.0)
    fams = fronts.families((1.0, 4.0), (2500.0,)) if quick else fronts.families()
    front_points = fronts.compute(fronts.ROADS, front_seeds, front_s, fams=fams,
                                  tyre_contact="linear")     # the paper's tyre (gap 13)
    plots.fronts(front_points, fronts.ROADS, fig / "fig12_fronts.png")
    lines += ["", "## Comfort against road holding: the fronts of each family", ""]
    lines += fronts.report_lines(front_points, fronts.ROADS, front_seeds, front_s)
    lines += ["![Fig 12](figures/fig12_fronts.png)", ""]
    lines += ["", "## What the runs show", ""] + _findings(
        traces, metrics, base.controller.force_limit_n, base.controller.fapismc_paper.phi)
    lines += [
        "",
        "## Figures", "",
        "![Fig 7](figures/fig7_kf_iso.png)", "",
        "The same filter under `fapismc-designed`, whose commands the actuator can follow:", "",
        "![Fig 7b](figures/fig7b_kf_iso_designed.png)", "", "![Fig 8](figures/fig8_gain_iso.png)", "",
        "![Fig 9](figures/fig9_iso.png)", "", "![Fig 10](figures/fig10_bump.png)", "",
        "![Fig 11](figures/fig11_gain_bump.png)", "",
        "## Gaps in the paper and how we resolved them", "", _gaps(traces, base, seed),
    ]
    report = out / "report.md"
    write_text(report, "\n".join(lines) + "\n")
    write_json(out / "metrics.json", {"roads": metrics, "criteria": criteria,
                                      "designed_target": target,
                                      "fronts": fronts.to_json(front_points)})
    return report
