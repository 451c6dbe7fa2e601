"""Comfort against road holding, family by family: the fronts of Wk RMS vs tyre-load RMS.

Each family of laws is swept over the one setting that trades comfort for road holding (the
skyhook damping; the tyre weight of the LQR family's, the designed FAPISMC's and the preview
laws' comfort cost), every point over the same seeds and roads. Per point and road the seeds
are pooled (RMS over all their samples; the worst travel and unloading of any seed). A point is
admissible when the travel stays within 0.08 m and the wheel never lifts (unloading < 1: the
lift-off margin 1 - unloading is positive); a family's front is its admissible points that no
other of its admissible points beats in both Wk and tyre load.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from controller_rt.controller import PREVIEW_LAWS
from suspension_hil.campaign.run import run_points
from suspension_hil.campaign.spec import Point
from suspension_hil.scenario import resolve
from suspension_hil.seeds import seeds_note

TRAVEL_LIMIT_M = 0.08
ROADS = ("B", "C", "D")
TYRE_WEIGHTS = (0.5, 1.0, 2.0, 4.0, 6.0, 10.0, 20.0, 50.0)   # 4: the preview laws'
SKYHOOK_C = (500.0, 1000.0, 2500.0, 5000.0, 10000.0)


def families(weights=TYRE_WEIGHTS, skyhook=SKYHOOK_C) -> dict[str, list[tuple[str, dict]]]:
    """family -> [(point label, controller settings)], in sweep order."""
    comfort = lambda law, w: {"law": law, "comfort": {"w_tyre": w}}           # noqa: E731
    preview = lambda law, w: {"law": law, "preview": {"weights": {"w_tyre": w}}}  # noqa: E731
    return {
        "passive": [("passive", {"law": "passive"})],
        "skyhook": [(f"c = {c:g} N s/m", {"law": "skyhook", "skyhook_c_n_s_per_m": c})
                    for c in skyhook],
        "LQR": [("lqr (the paper's weights)", {"law": "lqr"})]
        + [(f"lqr-comfort w_tyre = {w:g}", comfort("lqr-comfort", w)) for w in weights],
        "fapismc-designed": [(f"w_tyre = {w:g}", comfort("fapismc-designed", w))
                             for w in weights],
        "lqr-preview": [(f"w_tyre = {w:g}", preview("lqr-preview", w)) for w in weights],
        "fapismc-preview": [(f"w_tyre = {w:g}", preview("fapismc-preview", w))
                            for w in weights],
    }


@dataclass(frozen=True)
class FrontPoint:
    family: str
    label: str
    road: str
    wk_rms: float
    tyre_rms: float
    travel_max: float
    unloading_max: float
    seeds_lifting: int
    liftoff_per_km: float = 0.0         # flights per km, the mean over the seeds

    @property
    def admissible(self) -> bool:
        return self.travel_max <= TRAVEL_LIMIT_M and self.unloading_max < 1.0

    @property
    def liftoff_margin(self) -> float:
        return 1.0 - self.unloading_max


def _points(fams, roads, seeds, duration_s, speed_kmh, tyre_contact) -> list[Point]:
    out = []
    for family, sweep in fams.items():
        for label, ctrl in sweep:
            plant_preview = {"enabled": ctrl["law"] in PREVIEW_LAWS}   # the sensor: theirs only
            for road in roads:
                for seed in seeds:
                    s = resolve({"run": {"duration_s": duration_s, "seed": seed},
                                 "plant": {"road": f"iso8608:{road}", "speed_kmh": speed_kmh,
                                           "preview": plant_preview,
                                           "tyre_contact": tyre_contact},
                                 "controller": ctrl})
                    out.append(Point((("family", family), ("label", label), ("road", road)),
                                     seed, s))
    return out


def _pool(rows: list[dict]) -> dict:
    m = [r["metrics"] for r in rows]
    rms = lambda key: math.sqrt(sum(x[key] ** 2 for x in m) / len(m))      # noqa: E731
    return {"wk_rms": rms("body_acc_wk_rms"), "tyre_rms": rms("tyre_load_ratio_rms"),
            "travel_max": max(x["susp_travel_max"] for x in m),
            "unloading_max": max(x["tyre_unloading_max"] for x in m),
            "seeds_lifting": sum(x["tyre_unloading_max"] >= 1.0 for x in m),
            "liftoff_per_km": sum(x["tyre_liftoff_events_per_km"] for x in m) / len(m)}


def compute(roads=ROADS, seeds=(1, 2, 3, 4, 5), duration_s=60.0, speed_kmh=50.0,
            fams=None, workers=None, tyre_contact: str = "unilateral") -> list[FrontPoint]:
    """Every family's sweep on every road, seeds pooled (batched where the kernel can)."""
    fams = fams or families()
    rows = run_points(_points(fams, roads, seeds, duration_s, speed_kmh, tyre_contact),
                      workers)
    grouped: dict[tuple, list] = {}
    for r in rows:
        grouped.setdefault((r["family"], r["label"], r["road"]), []).append(r)
    order = [(f, label, road) for road in roads for f, sweep in fams.items()
             for label, _ in sweep]
    # in seed order, whatever order the workers finished in: the same sums every time
    return [FrontPoint(f, label, road, **_pool(sorted(grouped[(f, label, road)],
                                                      key=lambda r: r["seed"])))
            for f, label, road in order]


def front(points: list[FrontPoint]) -> list[FrontPoint]:
    """The admissible points no other admissible point beats in both Wk and tyre load."""
    ok = [p for p in points if p.admissible]
    return [p for p in ok if not any(q.wk_rms <= p.wk_rms and q.tyre_rms <= p.tyre_rms
                                     and (q.wk_rms, q.tyre_rms) != (p.wk_rms, p.tyre_rms)
                                     for q in ok)]


def best_at_passive_tyre_load(points: list[FrontPoint], passive: FrontPoint,
                              admissible: bool = True) -> FrontPoint | None:
    """The lowest Wk among the points (the admissible ones only, by default) whose tyre-load
    RMS is at most passive's."""
    ok = [p for p in points if (p.admissible or not admissible) and p.tyre_rms <= passive.tyre_rms]
    return min(ok, key=lambda p: p.wk_rms, default=None)


def by(points, road, family=None) -> list[FrontPoint]:
    return [p for p in points if p.road == road and (family is None or p.family == family)]


def report_lines(points: list[FrontPoint], roads, seeds, duration_s) -> list[str]:
    """The report's section: per road, the best of each family at passive's tyre load, then
    every point."""
    lines = [
        f"Every family swept over its comfort/road-holding setting, {len(seeds)} seeds × "
        f"{duration_s:g} s on ISO 8608 {', '.join(roads)} at 50 km/h, seeds pooled (RMS over "
        "all samples; worst travel and unloading of any seed). The preview laws see the road "
        "3.5 m ahead with 2 mm RMS noise and 10 % of the sensor's frames lost. Admissible: "
        "travel ≤ 0.08 m and the wheel never lifting (lift-off margin 1 − unloading > 0); "
        "lift-off per km is the mean over the seeds of the flights per km driven (a rate a run's "
        "length does not change, where the peak unloading grows with it). "
        "`suspension_hil/reports/fronts.py`.", "", f"Seeds: {seeds_note(seeds)}.", ""]
    for road in roads:
        passive = by(points, road, "passive")[0]
        lines += [f"### ISO 8608 {road}: the best of each family at tyre-load RMS ≤ passive's", "",
                  f"Passive: Wk {passive.wk_rms:.3f} m/s², tyre-load RMS {passive.tyre_rms:.3f}, "
                  f"lift-off margin {_lift(passive)}, lift-off {passive.liftoff_per_km:.2f} per km, "
                  f"travel {passive.travel_max:.3f} m.", "",
                  "| family | best at tyre load ≤ passive | Wk vs passive | lift-off margin | "
                  "travel max m | best of them also admissible | Wk vs passive |",
                  "|---|---|---|---|---|---|---|"]
        for family in dict.fromkeys(p.family for p in by(points, road)):
            if family == "passive":
                continue
            fam = by(points, road, family)
            best = best_at_passive_tyre_load(fam, passive, admissible=False)
            safe = best_at_passive_tyre_load(fam, passive)
            cells = (["none", "", "", ""] if best is None else
                     [best.label, _pct(best, passive), _lift(best), f"{best.travel_max:.3f}"])
            cells += ["none", ""] if safe is None else [safe.label, _pct(safe, passive)]
            lines.append(f"| {family} | " + " | ".join(cells) + " |")
        lines += ["", f"Every point on ISO 8608 {road} (* on its family's front, ✗ not "
                  "admissible):", "",
                  "| family | point | Wk RMS m/s² | vs passive | tyre-load RMS (× passive) | "
                  "lift-off margin | lift-off per km | travel max m |",
                  "|---|---|---|---|---|---|---|---|"]
        for family in dict.fromkeys(p.family for p in by(points, road)):
            fam = by(points, road, family)
            on = set(map(id, front(fam)))
            for p in fam:
                mark = "*" if id(p) in on else ("" if p.admissible else " ✗")
                lines.append(_row(p, passive, family, mark))
        lines.append("")
    return lines


def _lift(p: FrontPoint) -> str:
    return f"{p.liftoff_margin:+.2f}" + (f" ({p.seeds_lifting} seeds lift)" if p.seeds_lifting
                                         else "")


def _pct(p: FrontPoint, passive: FrontPoint) -> str:
    return f"{100 * (p.wk_rms / passive.wk_rms - 1):+.1f} %"


def _row(p: FrontPoint, passive: FrontPoint, family: str, mark: str = "") -> str:
    return (f"| {family} | {p.label}{mark} | {p.wk_rms:.3f} | {_pct(p, passive)} | "
            f"{p.tyre_rms:.3f} (×{p.tyre_rms / passive.tyre_rms:.2f}) | {_lift(p)} | "
            f"{p.liftoff_per_km:.2f} | {p.travel_max:.3f} |")


def to_json(points: list[FrontPoint]) -> list[dict]:
    return [{**p.__dict__, "admissible": p.admissible} for p in points]
