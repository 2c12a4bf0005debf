"""`drive commission --placement drive`: identified as in the host placement, then the board's
drive placement configured from the model found and checked with a speed hold, judged on the
simulated plant's true speed; its options refused before anything is energised."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import pytest
from typer.testing import CliRunner

from can_protocol import (
    ConfigOp,
    ConfigRequest,
    ConfigStatus,
    ConfigValue,
    Decoded,
    Transmitter,
    decode,
)
from can_protocol.config import ConfigIndex, Placement, table_crc
from can_protocol.errors import CannotRun, DriveFault
from cli import exitcodes
from cli.commission import CheckResult, passed_or_raise
from cli.main import app
from drive.commission import HostPlacementCommit
from drive.files import load_motor_file, save_motor_file
from tests.test_commission import FAR_DOWN


def test_commission_in_the_drive_placement_configures_the_board_and_holds_the_true_speed(
    tmp_path: Path,
) -> None:
    true = tmp_path / "true.toml"
    save_motor_file(true, FAR_DOWN)  # R, L, psi_f, J, B off Table 1 by 25-60 %
    out = tmp_path / "found.toml"
    args = ["commission", "--sim-motor", str(true), "--out", str(out), "--json"]
    res = CliRunner().invoke(
        app, [*args, "--rate", "2000", "--max-current", "3", "--placement", "drive"]
    )
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert load_motor_file(out).motor.p == 4  # the motor file is written as without the check
    check = summary["drive_placement"]
    # The host's outer loop at 1 kHz over the 2 kHz board for 0.3 s: 300 setpoint periods,
    # after the configuration exchange (a refused one would be named in "refused").
    assert (check["host_rate_hz"], check["periods"]) == (1000.0, 300)
    assert check["refused"] is None and check["faults"] == [] and check["passed"] is True
    # Judged on the plant's true speed; the host's encoder estimate given beside it; the
    # board's power stage off after.
    assert check["judged_on"] == "true_speed" and check["final_state"] == "SWITCH_ON_DISABLED"
    assert abs(check["speed_error_rpm"]) < 3.0
    # Measured: -0.23 % of 300 r/min (-0.70 r/min), 5.4 r/min peak to peak, true speed.
    assert abs(check["speed_error_true_percent"]) < 1.0
    assert abs(check["speed_error_true_rpm"]) == pytest.approx(
        3.0 * abs(check["speed_error_true_percent"])
    )
    assert "drive placement at 1000 Hz: held 300 r/min" in res.stderr


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--host-rate", "1000"], "--host-rate is the drive placement's; give --placement drive"),
        (["--placement", "drive", "--host-rate", "300"], "--host-rate must divide --rate 10000 Hz"),
        (["--placement", "drive", "--host-rate", "4000"], "--host-rate must lie between 100 and"),
        (["--placement", "sideways"], "--placement must be host or drive, got 'sideways'"),
        (  # on a bus too, before the bus is opened
            ["--placement", "drive", "--host-rate", "300", "-i", "virtual", "-c", "x"],
            "--host-rate must divide --rate 10000 Hz",
        ),
        (
            ["--placement", "drive", "--node", "1", "--node", "2"],
            "--placement drive commissions one node in this version",
        ),
    ],
)
def test_the_drive_placement_s_options_are_refused_before_anything_is_energised(
    tmp_path: Path, args: list[str], says: str
) -> None:
    out = tmp_path / "found.toml"
    res = CliRunner().invoke(app, ["commission", "--out", str(out), *args])
    assert res.exit_code == exitcodes.BAD_INPUT
    assert says in res.output.replace("\n", " ") and len(res.output.strip().splitlines()) == 1
    assert not out.exists()


def test_a_check_the_board_refused_is_exit_2_one_that_failed_exit_3() -> None:
    # On a bus, a version-2 board (or one without the drive placement's bit) refuses before
    # anything is energised: nothing was run, so exit 2 as for every refusal of the drive
    # placement; a check that ran and faulted or missed the speed is exit 3.
    refused = CheckResult(
        host_rate_hz=500.0,
        speed_rpm=300.0,
        periods=0,
        refused="drive placement: the ECU speaks protocol version 2, which has no drive"
        " placement (version 3 has)",
        faults=[],
        final_state="SWITCH_ON_DISABLED",
        speed_error_rpm=math.nan,
        speed_pp_rpm=math.nan,
    )
    with pytest.raises(CannotRun, match="refused: drive placement: the ECU speaks protocol"):
        passed_or_raise(refused)
    assert refused.to_dict()["judged_on"] == "encoder"
    assert refused.to_dict()["speed_error_true_percent"] is None
    # 4 r/min of 300 on the encoder: 1.33 %, beyond the 1 %.
    missed = replace(refused, refused=None, periods=150, speed_error_rpm=4.0, speed_pp_rpm=9.0)
    assert missed.judged_percent == pytest.approx(4.0 / 3.0)
    with pytest.raises(DriveFault, match=r"an encoder-speed error of \+1\.33 %"):
        passed_or_raise(missed)
    passed_or_raise(replace(missed, speed_error_rpm=-2.4))  # -0.8 %: passes


def _request(frames: list[tuple[int, bytes]]) -> ConfigRequest:
    (frame,) = frames
    got = decode(*frame)
    assert isinstance(got, Decoded) and isinstance(got.message, ConfigRequest)
    return got.message


def test_the_board_is_committed_back_to_the_host_placement_from_its_table_read_back() -> None:
    node, board = HostPlacementCommit(3), Transmitter(3)
    held = {i: 7 for i in ConfigIndex} | {ConfigIndex.PLACEMENT: int(Placement.DRIVE)}
    req = _request(node.tick(0.0))
    for i in ConfigIndex:  # every index read, in order
        assert (req.op, req.index) == (ConfigOp.READ, i)
        answer = ConfigValue(ConfigOp.READ, i, ConfigStatus.OK, held[i])
        out = node.on_frame(*board.encode(answer), 0.001)
        req = _request(out)
    assert (req.op, req.index, req.value) == (ConfigOp.WRITE, ConfigIndex.PLACEMENT, 0)
    assert node.tick(0.01) == []  # answered within RESEND_S: nothing sent again
    assert _request(node.tick(0.06)) == req  # not answered: sent again
    answer = ConfigValue(ConfigOp.WRITE, ConfigIndex.PLACEMENT, ConfigStatus.OK, 0)
    req = _request(node.on_frame(*board.encode(answer), 0.07))
    host = held | {ConfigIndex.PLACEMENT: int(Placement.HOST)}
    assert (req.op, req.value) == (ConfigOp.COMMIT, table_crc(host))
    assert not node.done
    node.on_frame(*board.encode(ConfigValue(ConfigOp.COMMIT, 0, ConfigStatus.OK, req.value)), 0.1)
    assert node.committed and node.done and node.error is None


def test_a_board_that_does_not_take_the_host_placement_is_said_so() -> None:
    node, board = HostPlacementCommit(1, timeout_s=1.0), Transmitter(1)
    node.tick(0.0)
    refused = ConfigValue(ConfigOp.READ, ConfigIndex.PLACEMENT, ConfigStatus.UNKNOWN_INDEX, 0)
    assert node.on_frame(*board.encode(refused), 0.01) == []
    assert node.done and not node.committed
    assert node.error == "READ 0: the ECU answered UNKNOWN_INDEX"
    silent = HostPlacementCommit(1, timeout_s=1.0)
    silent.tick(0.0)
    assert silent.tick(1.5) == [] and silent.error == "no answer from the ECU within 1 s"
