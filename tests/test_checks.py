"""Verdicts: [[checks]] parsed with clear errors, evaluated, written as JUnit XML, and the rig's
fail-safe quantities measured from a plant trace."""
import json
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from suspension_hil.checks import evaluate, failed, write_junit
from suspension_hil.cli import main
from suspension_hil.config import ConfigError
from suspension_hil.rig.report import fail_safe_episodes
from suspension_hil.scenario import resolve

def checks(*entries):
    return resolve({"checks": list(entries)}).checks


@pytest.mark.unit
@pytest.mark.parametrize("entry, field", [
    ({"quantity": "metrics.comfort", "op": "<=", "value": 1}, "checks[0].quantity"),
    ({"quantity": "miss_rate", "op": "=<", "value": 1}, "checks[0].op"),
    ({"quantity": "miss_rate", "op": "<=", "value": "low"}, "checks[0].value"),
    ({"quantity": "miss_rate", "op": "<=", "value": float("nan")}, "checks[0].value"),
    ({"quantity": "miss_rate", "op": "<=", "value": 1, "limit": 2}, "checks[0].limit"),
    ({"op": "<=", "value": 1}, "checks[0]"),
])
def test_a_bad_check_names_its_field(entry, field):
    with pytest.raises(ConfigError) as err:
        checks(entry)
    assert err.value.field.startswith(field), err.value


@pytest.mark.unit
def test_checks_as_a_table_or_twice_the_same_are_refused():
    with pytest.raises(ConfigError, match=r"array of tables \(\[\[checks\]\]\)"):
        resolve({"checks": {"quantity": "miss_rate"}})
    same = {"quantity": "miss_rate", "op": "<=", "value": 0.1}
    with pytest.raises(ConfigError, match="two checks have this name"):
        checks(same, same)


@pytest.mark.unit
def test_evaluate_passes_fails_and_says_what_it_could_not_measure():
    cs = checks({"quantity": "metrics.body_acc_wk_rms", "op": "<=", "value": 1.0},
                {"quantity": "metrics.force_peak", "op": "<", "value": 100.0},
                {"quantity": "miss_rate", "op": "<=", "value": 0.05, "name": "deadlines"},
                {"quantity": "recovery_cycles", "op": "<=", "value": 3})
    metrics = {"body_acc_wk_rms": 0.5, "force_peak": 300.0}
    rig = evaluate(cs, metrics, {"miss_rate": 0.01})
    assert [r.state for r in rig] == ["pass", "fail", "pass", "not measured"]
    assert failed(rig) == ["metrics.force_peak < 100", "recovery_cycles <= 3"]
    offline = evaluate(cs, metrics)
    assert [r.state for r in offline] == ["pass", "fail", "not applicable offline",
                                            "not applicable offline"]
    assert failed(offline) == ["metrics.force_peak < 100"]


@pytest.mark.unit
def test_junit_xml_has_a_case_per_check_and_the_failures(tmp_path):
    cs = checks({"quantity": "metrics.force_peak", "op": "<", "value": 100.0},
                {"quantity": "metrics.body_acc_wk_rms", "op": "<=", "value": 1.0},
                {"quantity": "miss_rate", "op": "<=", "value": 0.05})
    results = evaluate(cs, {"body_acc_wk_rms": 0.5, "force_peak": 300.0})
    suite = ET.parse(write_junit(tmp_path / "j.xml", "hil sim lqr", results)).getroot()
    assert suite.tag == "testsuite" and suite.get("tests") == "3"
    assert suite.get("failures") == "1" and suite.get("skipped") == "1"
    cases = {c.get("name"): c for c in suite.iter("testcase")}
    assert "needs < 100" in cases["metrics.force_peak < 100"].find("failure").get("message")
    assert cases["metrics.body_acc_wk_rms <= 1"].find("failure") is None
    assert cases["miss_rate <= 0.05"].find("skipped") is not None


@pytest.mark.unit
def test_hil_sim_exits_1_on_a_failed_check_and_writes_junit(tmp_path, capsys):
    scenario = tmp_path / "s.toml"
    scenario.write_text('[run]\nduration_s = 0.3\n[[checks]]\nquantity = "metrics.force_peak"\n'
                        'op = "<="\nvalue = 1.0\n')
    assert main(["sim", "--scenario", str(scenario), "--json",
                 "--junit", str(tmp_path / "j.xml")]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["checks"][0]["state"] == "fail" and out["checks"][0]["measured"] > 1.0
    assert ET.parse(tmp_path / "j.xml").getroot().get("failures") == "1"
    scenario.write_text(scenario.read_text().replace("value = 1.0", "value = 5000.0"))
    assert main(["sim", "--scenario", str(scenario)]) == 0


@pytest.mark.unit
def test_fail_safe_quantities_from_a_plant_trace():
    miss = np.zeros(40)
    fail_safe = np.zeros(40)
    miss[10:18] = 1                  # commands lost for 8 cycles
    fail_safe[15:21] = 1             # engaged on the 6th miss, released 3 cycles after return
    miss[30:33] = 1                  # a short loss: no engagement
    assert fail_safe_episodes(miss, fail_safe) == {"fail_safe_cycles": 6,
                                                    "recovery_cycles": 3}
    assert fail_safe_episodes(miss, np.zeros(40)) == {"fail_safe_cycles": 0,
                                                       "recovery_cycles": 0}


@pytest.mark.rig
def test_the_shipped_fault_campaign_passes_its_checks_and_a_failed_check_fails_the_run(tmp_path):
    from tests.helpers.rig import PORT, ROOT, metrics, rig
    campaign = tmp_path / "fault_campaign.toml"            # the shipped one, on a port of its own
    campaign.write_text((ROOT / "scenarios/fault_campaign.toml").read_text()
                        + f"\n[link.bus]\nport = {PORT + 44}\n")
    r, out = rig(tmp_path, "--scenario", str(campaign), "--no-trace",
                 "--junit", str(tmp_path / "campaign.xml"), name="campaign")
    m = metrics(out)
    assert r.returncode == 0, (r.stderr, m["checks"], m.get("failure"), m.get("link_verdict"),
                               m.get("faults"))
    assert [c["state"] for c in m["checks"]] == ["pass"] * 4, m["checks"]
    assert m["rig_quantities"]["fail_safe_cycles"] >= 5          # it did engage, on time
    assert ET.parse(tmp_path / "campaign.xml").getroot().get("failures") == "0"
    assert "| fail-safe within the 5-cycle timeout of a command loss |" in (out / "report.md").read_text()
    strict = tmp_path / "strict.toml"
    strict.write_text(f'[run]\nduration_s = 1.0\n[link.bus]\nport = {PORT + 45}\n'
                      '[[checks]]\nname = "no force at all"\nquantity = "metrics.force_peak"\n'
                      'op = "<="\nvalue = 1.0\n')
    r, out = rig(tmp_path, "--scenario", str(strict), "--no-trace", "--junit",
                 str(tmp_path / "strict.xml"), name="strict")
    m = metrics(out)
    assert r.returncode == 1 and m["failure"] == "checks failed: no force at all", m["failure"]
    assert ET.parse(tmp_path / "strict.xml").getroot().get("failures") == "1"
