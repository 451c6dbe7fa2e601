"""A campaign's results: the tidy table (one row per run: every axis value, the seed, every
metric) as CSV and Parquet, `summary.md` (per controller and axis value: the mean and a 95 %
interval over seeds, Student's t, the worst unloading and how many runs lifted the wheel), and
plots (the comfort / tyre-load front per controller, and
the spread over the payload where the campaign varies it)."""
from __future__ import annotations

import csv
import functools
import math
from collections import defaultdict
from pathlib import Path

import numpy as np
from scipy import stats

from suspension_hil.runtime.record import write_json, write_text
from suspension_hil.signals import METRIC_NAMES
from suspension_hil.seeds import seeds_note

SUMMARISED = ("body_acc_wk_rms", "tyre_load_ratio_rms", "tyre_unloading_max", "susp_travel_max",
              "tyre_liftoff_events_per_km")


def flat(rows: list[dict], axes: tuple[str, ...]) -> list[dict]:
    return [{**{a: r.get(a) for a in axes}, "seed": r["seed"], "key": r["key"],
             **{m: r["metrics"][m] for m in METRIC_NAMES}} for r in rows]


def write_table(out: Path, table: list[dict]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq
    tmp = out / "campaign.csv.tmp"
    with open(tmp, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(table[0]))
        writer.writeheader()
        writer.writerows(table)
    tmp.replace(out / "campaign.csv")
    tmp = out / "campaign.parquet.tmp"
    pq.write_table(pa.Table.from_pylist(table), tmp)
    tmp.replace(out / "campaign.parquet")


def mean_ci(values) -> tuple[float, float]:
    """The mean and the half-width of its 95 % interval (NaN for one value)."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], float)
    if v.size == 0:
        return math.nan, math.nan
    if v.size == 1:
        return float(v[0]), math.nan
    half = _t975(v.size - 1) * v.std(ddof=1) / math.sqrt(v.size)
    return float(v.mean()), float(half)


@functools.lru_cache(maxsize=None)
def _t975(dof: int) -> float:
    """Student's t 97.5 % quantile (scipy's ppf costs 0.2 ms a call; a summary asks for a
    few degrees of freedom thousands of times)."""
    return float(stats.t.ppf(0.975, dof))


def summary_md(name: str, table: list[dict], axes: tuple[str, ...], counts: dict,
               nominal: dict | None = None) -> str:
    """Per controller and value of each axis: over all the other axes (marginal), or, with
    `nominal`, over the runs whose other axes sit at their nominal values (one at a time)."""
    lines = [f"# Campaign: {name}", "",
             f"{len(table)} runs ({counts['run']} run now, {counts['skipped']} found done); "
             f"axes: {', '.join(axes) or 'none'}; seeds: "
             f"{len({r['seed'] for r in table})}. Mean ± half-width of the 95 % interval "
             f"over the seeds (Student's t).", "",
             f"Seeds: {seeds_note(r['seed'] for r in table)}.", ""]
    if nominal:
        lines += ["One axis at a time: each table varies one axis, the others at their nominal "
                  "values (" + ", ".join(f"{a} = {v}" for a, v in nominal.items()) + "). "
                  "Wk vs passive compares the means at the same axis value.", ""]
    group_by = [a for a in axes if a != "controller"]
    for axis in group_by or [None]:
        rows = _slice(table, axis, nominal) if axis else table
        title = f"By controller and {axis}" if axis else "By controller"
        lines += [f"## {title}", ""] + _table(rows, (axis,) if axis else (),
                                              "controller" in axes) + [""]
    if len(group_by) > 1 and not nominal:
        lines += ["## By controller and condition", "",
                  "Each combination of the other axes the campaign ran, on its own.", ""]
        lines += _table(table, tuple(group_by), "controller" in axes) + [""]
    return "\n".join(lines)


def _table(rows: list[dict], axes: tuple[str, ...], has_controller: bool) -> list[str]:
    """One row per controller and value of `axes` (a condition); passive at the same
    condition is the reference of the "vs passive" columns."""
    groups: dict = defaultdict(list)
    for r in rows:
        groups[(r.get("controller") if has_controller else "—",
                tuple(r.get(a) for a in axes))].append(r)
    passive = {value: {m: mean_ci(r.get(m) for r in rs)[0]
                       for m in ("body_acc_wk_rms", "tyre_load_ratio_rms")}
               for (ctrl, value), rs in groups.items() if ctrl == "passive"}
    head = "".join(f"{a} | " for a in axes)
    lines = ["| controller | " + head + " | ".join(SUMMARISED)
             + " | Wk vs passive | tyre load vs passive | worst unloading | runs lifting | runs |",
             "|---|" + "---|" * len(axes) + "---|" * len(SUMMARISED) + "---|" * 5]
    for (ctrl, value), rs in sorted(groups.items(), key=lambda kv: (
            str(kv[0][0]), tuple(_sortable(v) for v in kv[0][1]))):
        ref = passive.get(value) if ctrl != "passive" else None
        lines.append(f"| {ctrl} | " + "".join(f"{v} | " for v in value)
                     + " | ".join(_row_cells(rs, ref)) + " |")
    return lines


def _row_cells(rs: list[dict], ref: dict | None) -> list[str]:
    """A condition's cells: each summarised metric's mean ± its 95 % half-width, Wk and tyre
    load against passive's (`ref`), the worst unloading, the runs lifting and the runs."""
    stats = {m: mean_ci(r.get(m) for r in rs) for m in SUMMARISED}
    cells = [f"{mean:.4g}" + (f" ± {half:.2g}" if math.isfinite(half) else "")
             for mean, half in stats.values()]
    wk, load = stats["body_acc_wk_rms"][0], stats["tyre_load_ratio_rms"][0]
    cells.append(f"{100 * (wk / ref['body_acc_wk_rms'] - 1):+.1f} %" if ref else "")
    cells.append(f"×{load / ref['tyre_load_ratio_rms']:.3f}" if ref else "")
    unloading = [r["tyre_unloading_max"] for r in rs]
    return cells + [f"{max(unloading):.3g}", f"{sum(u >= 1.0 for u in unloading)}", f"{len(rs)}"]


def _sortable(v):
    return (0, v) if isinstance(v, (int, float)) else (1, str(v))


def _slice(table: list[dict], axis: str, nominal: dict | None) -> list[dict]:
    """The rows that vary `axis` alone: all of them without `nominal`."""
    return [r for r in table if all(r.get(a) == v for a, v in (nominal or {}).items()
                                    if a != axis)]


def plots(out: Path, table: list[dict], axes: tuple[str, ...],
          nominal: dict | None = None) -> list[Path]:
    from suspension_hil.figures import plt, save_figure
    made = []
    by_ctrl: dict = defaultdict(list)
    for r in table:
        by_ctrl[r.get("controller", "base")].append(r)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for ctrl, rs in sorted(by_ctrl.items()):
        ax.scatter([r["tyre_load_ratio_rms"] for r in rs], [r["body_acc_wk_rms"] for r in rs],
                   label=ctrl, s=14)
    ax.set_xlabel("tyre-load ratio RMS (road holding, lower is better)")
    ax.set_ylabel("Wk-weighted body acceleration RMS, m/s² (comfort)")
    ax.set_title("Comfort vs road holding, every run")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    made.append(save_figure(fig, out / "plots" / "comfort_vs_tyre_load.png"))
    labels = {"sprung_mass_scale": ("sprung mass scale (payload the controller does not know)",
                                    "spread_vs_payload.png"),
              "drop_rate": ("drop rate of both control frames", "wk_vs_drop_rate.png"),
              "burst_drop_rate": ("bursty (Gilbert-Elliott) drop rate", "wk_vs_burst_drop_rate.png"),
              "delay_cycles": ("extra command delay, cycles", "wk_vs_delay.png"),
              "speed_kmh": ("speed, km/h (the preview laws assume 50: a timing error)",
                            "wk_vs_speed.png"),
              "preview_noise_m": ("preview sensor noise RMS, m", "wk_vs_preview_noise.png"),
              "preview_dropout_rate": ("preview frames lost by the sensor",
                                       "wk_vs_preview_dropout.png")}
    for axis in (a for a in axes if a in labels):
        label, name = labels[axis]
        fig, ax = plt.subplots(figsize=(6, 4.5))
        sliced: dict = defaultdict(list)
        for r in _slice(table, axis, nominal):
            sliced[r.get("controller", "base")].append(r)
        for ctrl, rs in sorted(sliced.items()):
            values = sorted({r[axis] for r in rs})
            ms = [mean_ci(r["body_acc_wk_rms"] for r in rs if r[axis] == v) for v in values]
            ax.errorbar(values, [m for m, _ in ms],
                        yerr=[h if math.isfinite(h) else 0 for _, h in ms], label=ctrl,
                        capsize=3, marker="o")
        ax.set_xlabel(label)
        ax.set_ylabel("Wk RMS, m/s² (mean, 95 % interval)" if nominal else
                      "Wk RMS, m/s² (mean, 95 % interval over the rest)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        made.append(save_figure(fig, out / "plots" / name))
    return made


def write_folder(out: Path, campaign, result: dict) -> dict:
    table = flat(result["rows"], campaign.axes)
    write_table(out, table)
    write_text(out / "summary.md", summary_md(campaign.name, table, campaign.axes, result,
                                              campaign.nominal))
    write_json(out / "campaign.json", {**campaign.resolved, "run": result["run"],
                                       "skipped": result["skipped"]})
    plots(out, table, campaign.axes, campaign.nominal)
    return {"rows": len(table), "run": result["run"], "skipped": result["skipped"]}
