"""skidsim.compose without a Docker Engine: the faults it takes and refuses. The fault runs
themselves are tests/compose/run.sh's (a compose project with a kill and a hang)."""

import pytest

from skidsim.compose import ComposeError, Fault, FaultOutcome, Report, main


def test_a_fault_is_parsed_from_service_at_seconds():
    assert Fault.parse("kill", "plant@30") == Fault("kill", "plant", 30.0)
    assert Fault.parse("hang", "controller@60.5") == Fault("hang", "controller", 60.5)


@pytest.mark.parametrize("action,text", [
    ("kill", "plant"),              # no time
    ("kill", "plant@soon"),         # not a number
    ("kill", "recorder@30"),        # not replaced by the run
    ("kill", "time-master@30"),
    ("hang", "plant@-1"),
    ("hang", "plant@inf"),
    ("stop", "plant@30"),
])
def test_faults_the_run_cannot_recover_from_are_refused(action, text):
    with pytest.raises(ComposeError):
        Fault.parse(action, text)


def test_a_report_is_ok_only_with_every_fault_recovered_and_clean_exits():
    report = Report("p", "r", faults=[FaultOutcome(Fault("kill", "plant", 30.0), epoch=1)],
                    completed=True, exit_codes={"time-master": 0, "recorder": 0})
    assert report.ok and report.to_json()["faults"][0]["recovered"]
    report.faults.append(FaultOutcome(Fault("hang", "controller", 60.0)))
    assert not report.ok
    report.faults.pop()
    report.exit_codes["recorder"] = 1
    assert not report.ok


def test_the_command_needs_a_fault(capsys):
    assert main(["fault"]) == 2
    assert "no fault" in capsys.readouterr().err
