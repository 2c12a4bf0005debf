"""Bad options on the command line: one line on stderr, exit code 2, no traceback."""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["run", "--rate", "abc"], "Invalid value for '--rate'"),
        (["run", "--bogus"], "No such option: --bogus"),
        (["nope"], "No such command 'nope'"),
        (["bench", "control", "--scenario", "nope"], "unknown scenario 'nope'"),
        (["run", "--spin-us", "-1"], "--spin-us must be >= 0, got -1"),
        (["sim", "--spin-us", "-5"], "--spin-us must be >= 0, got -5"),
    ],
)
def test_bad_options_give_one_line_and_exit_2(args: list[str], words: str) -> None:
    res = subprocess.run(
        [sys.executable, "-c", "from cli.main import main; main()", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, res.stderr
    assert words in lines[0]
    assert "Traceback" not in res.stderr


def test_help_still_exits_0() -> None:
    res = subprocess.run(
        [sys.executable, "-c", "from cli.main import main; main()", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0
    assert "commission" in res.stdout


def test_ctrl_c_during_the_imports_is_one_line_and_exit_130() -> None:
    """The console script imports the application inside ``main``: a Ctrl-C among the
    imports (seconds on a loaded machine) is an interruption, not a traceback."""
    proc = subprocess.Popen(
        [sys.executable, "-X", "importtime", "-c", "from cli.main import main; main()", "run"],
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stderr is not None
    # -X importtime reports each import as it finishes: typer is the first import of main(),
    # numpy, scipy, matplotlib and python-can come after it.
    for line in proc.stderr:
        if line.rstrip().endswith("| typer"):
            break
    proc.send_signal(signal.SIGINT)
    rest = proc.stderr.read()
    assert proc.wait(timeout=60) == 130
    assert "Traceback" not in rest
    assert [ln for ln in rest.splitlines() if not ln.startswith("import time:")] == ["interrupted"]


def test_outcome_tells_a_fault_from_an_unstable_run_from_a_good_one() -> None:
    from can_protocol import State
    from cli.run import outcome
    from drive.host import HostReport

    good = HostReport(final_state=State.SWITCH_ON_DISABLED)
    assert outcome(good, {"stable": True, "iq_pp_a": 0.3}) == "completed"
    assert outcome(good, {"dip_rpm": 18.0}) == "completed"
    assert outcome(good, {"stable": False}) == "unstable"
    assert outcome(HostReport(final_state=State.FAULT, faults=["OVERCURRENT"]), {}) == "fault"
    lost = HostReport(final_state=State.OPERATION_ENABLED, host_fault="FEEDBACK_LOST: ...")
    assert outcome(lost, {"stable": False}) == "fault"


def test_help_lists_the_exit_codes() -> None:
    for args in (["--help"], ["run", "--help"], ["sim", "--help"]):
        res = subprocess.run(
            [sys.executable, "-c", "from cli.main import main; main()", *args],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert res.returncode == 0
        text = " ".join(res.stdout.split())
        assert "Exit codes: 0 completed with no fault; 2 bad input or cannot start" in text
        assert "130 interrupted" in text


def test_ctrl_c_stops_conformance_with_exit_130_when_started_with_sigint_ignored() -> None:
    """A shell starts a background job with SIGINT ignored, and Python keeps it so: conformance
    (on a bus where no ECU answers, which it waits for) must still stop on Ctrl-C, exit 130."""
    from tests.udp import DRIVE, private_udp, wait_for

    group, _, env = private_udp()
    proc = subprocess.Popen(
        [*DRIVE, "conformance", "-i", "udp_multicast", "-c", group],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=env,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )
    assert proc.stderr is not None
    try:
        wait_for(proc.stderr, "Ctrl-C stops", timeout=60)
        proc.send_signal(signal.SIGINT)
        rest = proc.stderr.read().decode()
        assert proc.wait(timeout=60) == 130
    finally:
        proc.kill()
        proc.wait()
    assert rest.strip().splitlines()[-1].startswith("interrupted:"), rest
