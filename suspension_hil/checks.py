"""Verdicts: a scenario's `[[checks]]`, each a quantity, a comparison and a threshold.

A quantity is a physical metric of the run (`metrics.body_acc_wk_rms`, any key `hil sim`
reports) or one of the rig's link and timing quantities (RIG_QUANTITIES), which
`suspension_hil.rig.report` measures:

- `miss_rate`: plant deadline misses per cycle;
- `corrupt_accepted`: frames the fault bus corrupted that no receiver rejected (E2E missed);
- `fail_safe_cycles`: the longest run of missed commands before the fail-safe engaged;
- `recovery_cycles`: the most cycles with commands back before the fail-safe released;
- `frames_nobody_injected`: bad, foreign and out-of-sequence frames the faults do not explain;
- `signals.MESSAGE.SIGNAL.STAT`: a mapped signal's min, max, mean, rms or abs_max over the run
  (a plant on a user's contract, suspension_hil.mapping).

A check passes, fails, or is `not measured` (a metric a run that never cycled has none of),
which fails too: a verdict that could not be reached is not a pass. In `hil sim` the rig
quantities are `not applicable offline` and neither pass nor fail. The results
go into `metrics.json`, the report's verdict table and, with `--junit FILE`, JUnit XML; a
failed check makes the run exit 1.
"""
from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping
from xml.etree import ElementTree as ET

from suspension_hil.config import build, finite, require
from suspension_hil.signals import METRIC_NAMES

OPS = {"<": operator.lt, "<=": operator.le, ">": operator.gt, ">=": operator.ge,
       "==": operator.eq, "!=": operator.ne}
RIG_QUANTITIES = ("miss_rate", "corrupt_accepted", "fail_safe_cycles", "recovery_cycles",
                  "frames_nobody_injected")
PASS, FAIL, NOT_MEASURED, OFFLINE = "pass", "fail", "not measured", "not applicable offline"
SIGNAL_STATS = ("min", "max", "mean", "rms", "abs_max")


def signal_statistics(columns: Mapping[str, Any]) -> dict[str, Any]:
    """`signals.COLUMN.STAT` for every column (NaN samples, of a message not valid, left out)."""
    import numpy as np
    out = {}
    for name, values in columns.items():
        v = np.asarray(values, float)
        v = v[np.isfinite(v)]
        if not v.size:
            continue
        stats = {"min": v.min(), "max": v.max(), "mean": v.mean(),
                 "rms": np.sqrt(np.mean(v ** 2)), "abs_max": np.abs(v).max()}
        out.update({f"signals.{name}.{k}": float(x) for k, x in stats.items()})
    return out


@dataclass(frozen=True)
class Check:
    quantity: str
    op: str
    value: float
    name: str = ""

    def __post_init__(self) -> None:
        known = [f"metrics.{m}" for m in METRIC_NAMES] + list(RIG_QUANTITIES)
        if self.quantity.startswith("signals."):
            # a mapped signal's statistic: signals.MESSAGE.SIGNAL.STAT (the mapping is checked
            # to have the signal before a run; suspension_hil.mapping)
            parts = self.quantity.split(".")
            require(len(parts) == 4 and parts[3] in SIGNAL_STATS, "quantity", self.quantity,
                    f"a mapped signal's statistic is signals.MESSAGE.SIGNAL.STAT with STAT one "
                    f"of {', '.join(SIGNAL_STATS)}")
        else:
            require(self.quantity in known, "quantity", self.quantity,
                    f"unknown (known: {', '.join(known)}, or signals.MESSAGE.SIGNAL.STAT)")
        require(self.op in OPS, "op", self.op, f"must be one of {' '.join(OPS)}")
        finite("value", self.value)

    @property
    def label(self) -> str:
        return self.name or f"{self.quantity} {self.op} {self.value:g}"


def parse_checks(entries: Iterable[Mapping[str, Any]], where: str = "checks") -> tuple[Check, ...]:
    checks = tuple(build(Check, entry, f"{where}[{i}]") for i, entry in enumerate(entries))
    labels = [c.label for c in checks]
    for label in labels:
        require(labels.count(label) == 1, where, label, "two checks have this name")
    return checks


@dataclass(frozen=True)
class CheckResult:
    """One check's result: the value measured (None: not measured) and its state (PASS, FAIL,
    NOT_MEASURED, OFFLINE)."""
    name: str
    quantity: str
    op: str
    threshold: float
    measured: Any
    state: str

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CheckResult:
        return cls(d["name"], d["quantity"], d["op"], d["threshold"], d["measured"], d["state"])

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "quantity": self.quantity, "op": self.op,
                "threshold": self.threshold, "measured": self.measured, "state": self.state}


def evaluate(checks: Iterable[Check], metrics: Mapping[str, float],
             rig: Mapping[str, float] | None = None) -> list[CheckResult]:
    """One result per check: its measured value (None: not measured) and its state. `rig`
    None: an offline run, where the rig's quantities do not exist."""
    results = []
    for c in checks:
        if c.quantity.startswith("metrics."):
            measured = metrics.get(c.quantity.removeprefix("metrics."))
        else:
            measured = None if rig is None else rig.get(c.quantity)
        if measured is None and rig is None and not c.quantity.startswith("metrics."):
            state = OFFLINE
        elif measured is None or (isinstance(measured, float) and math.isnan(measured)):
            state = NOT_MEASURED
        else:
            state = PASS if OPS[c.op](measured, c.value) else FAIL
        results.append(CheckResult(c.label, c.quantity, c.op, c.value, measured, state))
    return results


def failed(results: Iterable[CheckResult]) -> list[str]:
    return [r.name for r in results if r.state in (FAIL, NOT_MEASURED)]


def table_md(results: list[CheckResult]) -> list[str]:
    if not results:
        return []
    lines = ["| check | measured | verdict |", "|---|---|---|"]
    for r in results:
        m = r.measured
        shown = "—" if m is None else (f"{m:.4g}" if isinstance(m, float) else str(m))
        lines.append(f"| {r.name} | {shown} | {r.state} |")
    return lines + [""]


def write_junit(path: Path, suite: str, results: list[CheckResult]) -> Path:
    """JUnit XML, one test case per check, as CI systems read it."""
    from suspension_hil.runtime.record import write_text
    bad = failed(results)
    skipped = sum(r.state == OFFLINE for r in results)
    root = ET.Element("testsuite", name=suite, tests=str(len(results)), failures=str(len(bad)),
                      errors="0", skipped=str(skipped))
    for r in results:
        case = ET.SubElement(root, "testcase", classname=suite, name=r.name)
        if r.state == OFFLINE:
            ET.SubElement(case, "skipped", message=r.state)
        elif r.state != PASS:
            ET.SubElement(case, "failure", type=r.state.replace(" ", "_"),
                          message=f"{r.quantity} = {r.measured} (needs {r.op} "
                                  f"{r.threshold:g})")
    ET.indent(root)
    return write_text(Path(path), ET.tostring(root, encoding="unicode", xml_declaration=True)
                      + "\n")
