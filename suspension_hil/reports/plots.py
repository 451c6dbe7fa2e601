"""PNG figures of runs (matplotlib, headless)."""
from __future__ import annotations

from pathlib import Path

from suspension_hil.figures import plt, save_figure

STATE_LABELS = ("suspension deflection (m)", "body velocity (m/s)", "tyre deflection (m)",
                "wheel velocity (m/s)")


def kf_vs_truth(trace, path: Path, title: str = "") -> Path:
    """Fig 7: each state, truth and Kalman estimate."""
    fig, axes = plt.subplots(4, 1, figsize=(9, 8), sharex=True)
    for i, ax in enumerate(axes):
        ax.plot(trace.t, trace.x[:, i], label="truth", lw=1.2)
        ax.plot(trace.t, trace.x_hat[:, i], "--", label="KF estimate", lw=1.0)
        ax.set_ylabel(STATE_LABELS[i], fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(title)
    axes[-1].set_xlabel("time (s)")
    return save_figure(fig, path)


def adaptive_gain(traces: dict, path: Path, title: str = "") -> Path:
    """Figs 8 and 11: k_hat over time for each adaptive law."""
    fig, ax = plt.subplots(figsize=(9, 3.5))
    for name, tr in traces.items():
        ax.plot(tr.t, tr.k_hat, label=name)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("adaptive gain k_hat")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title)
    return save_figure(fig, path)


def comparison(traces: dict, path: Path, title: str = "") -> Path:
    """Figs 9 and 10: body acceleration, suspension and tyre deflection, force per controller."""
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    rows = (("body acceleration (m/s²)", lambda tr: tr.y_true[:, 0]),
            ("suspension deflection (m)", lambda tr: tr.x[:, 0]),
            ("tyre deflection (m)", lambda tr: tr.x[:, 2]),
            ("actuator force (N)", lambda tr: tr.force))
    for ax, (label, get) in zip(axes, rows):
        for name, tr in traces.items():
            ax.plot(tr.t, get(tr), label=name, lw=0.9)
        ax.set_ylabel(label, fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=3, loc="upper right")
    axes[0].set_title(title)
    axes[-1].set_xlabel("time (s)")
    return save_figure(fig, path)


def run_plots(trace, folder: Path) -> list[Path]:
    """The plots of a single run."""
    folder = Path(folder)
    out = [kf_vs_truth(trace, folder / "kf_estimate.png", "Kalman estimate vs truth"),
           comparison({"run": trace}, folder / "signals.png", "body, suspension, tyre, force")]
    return out


def fronts(points, roads, path: Path) -> Path:
    """Wk RMS against tyre-load RMS, both relative to passive, one panel per road: each
    family's sweep as a line, admissible points filled, the others hollow (reports.fronts)."""
    fig, axes = plt.subplots(1, len(roads), figsize=(5 * len(roads), 4.6), squeeze=False)
    families = list(dict.fromkeys(p.family for p in points))
    colours = dict(zip(families, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    for ax, road in zip(axes[0], roads):
        here = [p for p in points if p.road == road]
        passive = next(p for p in here if p.family == "passive")
        for family in families:         # the line in order of tyre load, the points as swept
            fam = sorted((p for p in here if p.family == family), key=lambda p: p.tyre_rms)
            x = [p.tyre_rms / passive.tyre_rms for p in fam]
            y = [p.wk_rms / passive.wk_rms for p in fam]
            c = colours[family]
            ax.plot(x, y, "-", color=c, lw=1, alpha=0.6)
            for xi, yi, p in zip(x, y, fam):
                ax.plot(xi, yi, "o", color=c, mfc=c if p.admissible else "none", ms=6,
                        label=family if p is fam[0] and road == roads[0] else None)
        ax.axvline(1.0, color="grey", ls="--", lw=0.8)
        ax.axhline(1.0, color="grey", ls=":", lw=0.8)
        ax.set_xlabel("tyre-load RMS / passive")
        ax.set_ylabel("Wk body acceleration RMS / passive")
        ax.set_title(f"ISO 8608 {road}, 50 km/h")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7, title="filled: travel ≤ 0.08 m, wheel down", title_fontsize=7)
    return save_figure(fig, path)
