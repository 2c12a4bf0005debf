"""Bad input: exit code 2 and one line naming the problem, before any frame is sent."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import can
import pytest
from typer.testing import CliRunner, Result

from cli.main import app

ROOT = Path(__file__).resolve().parent.parent

GOOD = """[motor]
R = 2.857
L = 8.5e-3
psi_f = 0.175
pole_pairs = 4
J = 0.003
B = 0.008
[encoder]
counts_per_rev = 16384
offset = 0.0
"""


def refused(res: Result, *names: str) -> None:
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    assert res.stdout == ""
    for name in names:
        assert name in lines[0]


def nothing_sent(bus: can.BusABC) -> None:
    assert bus.recv(timeout=0.05) is None


MOTOR_CASES = [
    (GOOD.replace("R = 2.857\n", ""), ["R", "missing"]),
    (GOOD.replace("[motor]", "[motor"), ["not valid TOML"]),
    (GOOD.replace("L = 8.5e-3", 'L = "8.5 mH"'), ["L", "not a number"]),
    (GOOD.replace("J = 0.003", "J = 0"), ["J", "must be positive"]),
    (GOOD.replace("psi_f = 0.175", "psi_f = -0.175"), ["psi_f", "must be positive"]),
    (GOOD.replace("pole_pairs = 4", "pole_pairs = 0"), ["pole_pairs", "must be positive"]),
    (GOOD.replace("counts_per_rev = 16384", "counts_per_rev = -1"), ["counts_per_rev"]),
    ("", ["[motor]", "missing"]),
]


@pytest.mark.parametrize(("text", "names"), MOTOR_CASES)
@pytest.mark.parametrize("command", ["run", "sim"])
def test_bad_motor_files_are_refused_naming_the_key(
    tmp_path: Path, channel: tuple[str, can.BusABC], command: str, text: str, names: list[str]
) -> None:
    path = tmp_path / "motor.toml"
    path.write_text(text)
    name, bus = channel
    args = [command, "--motor", str(path), "-i", "virtual", "-c", name, "--duration", "1"]
    refused(CliRunner().invoke(app, args), str(path), *names)
    nothing_sent(bus)


def test_a_good_motor_file_is_accepted(tmp_path: Path) -> None:
    path = tmp_path / "motor.toml"
    path.write_text(GOOD)
    res = CliRunner().invoke(
        app, ["run", "--motor", str(path), "--speed", "100", "--duration", "0.03"]
    )
    assert res.exit_code == 0, res.output


def test_the_embedded_run_with_a_bad_motor_file_writes_nothing(tmp_path: Path) -> None:
    path = tmp_path / "motor.toml"
    path.write_text(GOOD.replace("B = 0.008", "B = -1"))
    out = tmp_path / "out"
    refused(CliRunner().invoke(app, ["run", "--motor", str(path), "--out", str(out)]), "B")
    assert not out.exists()  # no frame log: nothing ran


def test_unknown_scenario(tmp_path: Path) -> None:
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["run", "--scenario", "load_stpe", "--out", str(out)])
    refused(res, "unknown scenario 'load_stpe'", "load_step")
    assert not out.exists()


@pytest.mark.parametrize("command", ["run", "sim"])
def test_a_rate_over_the_bus_budget(command: str) -> None:
    res = CliRunner().invoke(
        app, [command, "-i", "socketcan", "-c", "can0", "-b", "500000", "--rate", "5000"]
    )
    refused(res, "exceeds the 80 % limit")


@pytest.mark.parametrize("command", ["run", "sim"])
def test_an_unknown_interface(command: str) -> None:
    refused(CliRunner().invoke(app, [command, "-i", "nosuchcan", "-c", "x"]), "'nosuchcan'")


@pytest.mark.parametrize("command", ["run", "sim"])
def test_an_ipv4_channel_is_refused(command: str) -> None:
    # Any IPv4 address is refused before a socket exists (IPv4 groups included); a
    # documentation address (RFC 5737) keeps IPv4 multicast groups out of the tree.
    res = CliRunner().invoke(app, [command, "-i", "udp_multicast", "-c", "192.0.2.1"])
    refused(res, "192.0.2.1", "IPv6")


@pytest.mark.parametrize(
    ("option", "names"),
    [
        ("loss=2", ["loss", "[0, 1]"]),
        ("bogus=1", ["unknown kind 'bogus'"]),
        ("seed", ["KIND=VALUE"]),
    ],
)
@pytest.mark.parametrize("command", ["run", "sim"])
def test_bad_inject_options(
    channel: tuple[str, can.BusABC], command: str, option: str, names: list[str]
) -> None:
    name, bus = channel
    args = [command, "--inject", option, "--duration", "1"]
    if command == "sim":
        args += ["-i", "virtual", "-c", name]
    refused(CliRunner().invoke(app, args), *names)
    nothing_sent(bus)


def test_inject_is_refused_for_a_remote_ecu(channel: tuple[str, can.BusABC]) -> None:
    name, bus = channel
    res = CliRunner().invoke(app, ["run", "-i", "virtual", "-c", name, "--inject", "loss=0.1"])
    refused(res, "--inject", "drive sim")
    nothing_sent(bus)


def test_sim_at_a_rate_too_low_for_the_encoder_check(channel: tuple[str, can.BusABC]) -> None:
    name, bus = channel
    res = CliRunner().invoke(app, ["sim", "-i", "virtual", "-c", name, "--rate", "150"])
    refused(res, "--rate 150 Hz", "encoder")
    nothing_sent(bus)


@pytest.mark.parametrize(
    ("args", "names"),
    [
        (["--duration", "inf"], ["--duration", "not finite"]),
        (["--duration", "nan"], ["--duration"]),
        (["--duration", "1e9"], ["--duration", "3600"]),
        (["--speed", "nan"], ["--speed", "not finite"]),
        (["--speed", "inf"], ["--speed", "not finite"]),
        (["--speed", "1e6"], ["--speed", "must lie in"]),
        (["--peer-timeout", "inf"], ["--peer-timeout", "not finite"]),
        (["--spin-us", "inf"], ["--spin-us", "not finite"]),
        (["-b", "-1"], ["-b/--bitrate", "must be positive"]),
        (["--seed", "-1"], ["--seed", "non-negative"]),
        (["--scenario", ""], ["unknown scenario ''"]),
        (["--out", ""], ["--out: an empty path"]),
        (["--out", "/dev/null/x"], ["--out /dev/null/x"]),
        (["--scenario", "load_step", "--duration", "0.05"], ["ends before", "0.1 s"]),
        (["--speed", "100", "--duration", "300", "--rate", "10000"], ["2000000 periods"]),
    ],
)
def test_bad_run_options_are_refused_before_anything_runs(
    tmp_path: Path, args: list[str], names: list[str]
) -> None:
    refused(CliRunner().invoke(app, ["run", *args]), *names)


SCENARIO = """name = "mine"
duration = 0.2
kind = "load_step"
events = [0.05, 0.1]
[speed_ref_rpm]
points = [[0.0, 300.0]]
[tau_load]
points = [[0.0, 0.0], [0.05, 2.0], [0.1, 0.0]]
"""


@pytest.mark.parametrize(
    ("edit", "names"),
    [
        (("duration = 0.2", "duration = inf"), ["duration", "not finite"]),
        (("duration = 0.2", "duration = nan"), ["duration", "not finite"]),
        (("duration = 0.2", "duration = -1"), ["duration", "must be positive"]),
        (("duration = 0.2", "duration = 0"), ["duration", "must be positive"]),
        (("events = [0.05, 0.1]", "events = [nan, 0.1]"), ["events", "not finite"]),
        (("events = [0.05, 0.1]", "events = [-5.0, 0.1]"), ["events", "non-negative"]),
        (("events = [0.05, 0.1]", "events = [0.05]"), ["load_step scenario has 2 event(s)"]),
        (("events = [0.05, 0.1]", "events = [0.1, 0.05]"), ["load off", "must follow"]),
        (("events = [0.05, 0.1]", "events = [0.05, 0.3]"), ["before the end of the run"]),
        (('kind = "load_step"', 'kind = "loadstep"'), ["kind: must be one of"]),
        (("[tau_load]", "[tau_lod]"), ["tau_lod: unknown key"]),
        (("name =", "nmae ="), ["nmae: unknown key"]),
        (("[tau_load]", "[plant]\nX = 2\n[tau_load]"), ["[plant] X: unknown key"]),
        (("[tau_load]", "[plant]\nL = 1e9\n[tau_load]"), ["[plant] L: must lie in"]),
        (("[0.0, 300.0]", "[0.0, 1e9]"), ["speed_ref_rpm value", "must lie in"]),
    ],
)
def test_bad_scenario_files_are_refused_naming_the_key(
    tmp_path: Path, edit: tuple[str, str], names: list[str]
) -> None:
    path = tmp_path / "mine.toml"
    text = SCENARIO.replace(*edit)
    assert text != SCENARIO
    path.write_text(text)
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["run", "--scenario", str(path), "--out", str(out)])
    refused(res, str(path), *names)
    assert not out.exists()


def test_a_good_scenario_file_runs(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text(SCENARIO)
    res = CliRunner().invoke(app, ["run", "--scenario", str(path), "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["outcome"] == "completed"


@pytest.mark.parametrize("content", [b"\x00\x01binary", "[motor]\n".encode("utf-16")])
def test_binary_and_utf16_scenario_files_are_one_line(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "s.toml"
    path.write_bytes(content)
    refused(CliRunner().invoke(app, ["run", "--scenario", str(path)]), str(path))
    refused(CliRunner().invoke(app, ["run", "--scenario", str(tmp_path)]), "unknown scenario")


def test_a_directory_as_scenario_file_is_one_line(tmp_path: Path) -> None:
    d = tmp_path / "dir.toml"
    d.mkdir()
    refused(CliRunner().invoke(app, ["run", "--scenario", str(d)]), "is a directory")


@pytest.mark.parametrize(
    ("args", "line"),
    [
        (["run", "--scenario", "nope"], "--scenario: unknown scenario 'nope'; choose from"),
        (["bench", "control", "--scenario", "nope"], "--scenario: unknown scenario 'nope'"),
        (["sweep", "--scenario", "nope", "-p", "L=1"], "--scenario: unknown scenario 'nope'"),
        (["run", "--controller", "pid"], "--controller: unknown controller 'pid'; choose from"),
        (["bench", "control", "--controller", "pid"], "--controller: unknown controller 'pid'"),
        (["bench", "control", "--matrix", "--controller", "pid"], "--controller: unknown"),
        (["sweep", "-s", "load_step", "-p", "L=1", "--controller", "pid"], "--controller: unkn"),
        (["run", "--inject", "loss=2"], "--inject loss=2.0: a probability"),
        (["run", "--bandwidth", "speed=x"], "--bandwidth 'speed=x': speed is not a number"),
        (["sweep", "-s", "load_step", "-p", "L=abc"], "--param: 'L=abc': value 'abc' is not a"),
    ],
)
def test_the_command_line_names_the_option_in_front_of_the_librarys_error(
    args: list[str], line: str
) -> None:
    refused(CliRunner().invoke(app, args), line)


def test_library_errors_name_no_command_line_option() -> None:
    from drive.control import Bandwidths, preset
    from drive.files import with_overrides
    from sim_backend.experiments import Grid, Sweep, find_scenario, resolve_scenario
    from sim_backend.inject import parse_injection

    grid = Grid.parse(["L=1"])
    calls = [
        lambda: find_scenario("nope"),
        lambda: resolve_scenario("nope"),
        lambda: preset("pid"),
        lambda: Sweep(find_scenario("load_step"), grid, ("pid",)),
        lambda: Sweep(find_scenario("load_step"), grid, ()),
        lambda: parse_injection(["loss=2"]),
        lambda: parse_injection(["bogus=1"]),
        lambda: parse_injection(["seed"]),
        lambda: parse_injection(["stall_after_s=-1"]),
        lambda: Grid.parse([]),
        lambda: Grid.parse(["L=1", "L=2"]),
        lambda: Grid.parse(["L=0.5:2"]),
        lambda: with_overrides(Bandwidths(), ["speed"]),
        lambda: with_overrides(Bandwidths(), ["speed=-1"]),
    ]
    for call in calls:
        with pytest.raises(ValueError) as info:
            call()
        assert "--" not in str(info.value), str(info.value)


def _bad_files(where: Path) -> dict[str, str]:
    """Inputs no command can use, by the name the table below gives them."""
    files = {
        "deep": "a = " + "[" * 5000 + "]" * 5000 + "\n",  # RecursionError in tomllib
        "utf16": "[tuning]\nspeed = 200\n".encode("utf-16"),
        "binary": bytes(range(128, 256)) * 4,
        "blf": bytes(200),  # no BLF header
        "empty_log": b"",
        "garbage_asc": b"this is not a log\n" * 3,
        "foreign_log": b"(0.0) vcan0 123#00\n(0.1) vcan0 7FF#0011\n",
        "trace_csv": b"t,speed_rpm\n0,1\n1,2\n",
    }
    out = {}
    for name, content in files.items():
        path = where / (name.replace("_", ".") if "_" in name else f"{name}.toml")
        path.write_bytes(content.encode() if isinstance(content, str) else content)
        out[name] = str(path)
    out["blf"] = str(Path(out["blf"]).rename(where / "bad.blf"))
    fifo = where / "fifo"
    os.mkfifo(fifo)
    out["fifo"] = str(fifo)
    (where / "dir.csv").mkdir()
    out["dir_csv"] = str(where / "dir.csv")
    out["same_csv"] = str(where / "same.csv")
    return out


UDP = ["-i", "udp_multicast", "-c", "ff11::7079:dead:beef"]

BAD_INPUT_TABLE: list[tuple[list[str], str]] = [
    # input files: one reader, with a cap (drive/files/inputs.py)
    (["run", "--scenario", "{deep}"], "nested too deeply"),
    (["run", "--motor", "{deep}"], "nested too deeply"),
    (["commission", "--sim-motor", "{deep}"], "nested too deeply"),
    (["bench", "control", "--motor", "{deep}"], "nested too deeply"),
    (["run", "--motor", "/dev/zero"], "not a regular file"),
    (["run", "--key", "/dev/urandom", "--speed", "10"], "not a regular file"),
    (["commission", "--expect-motor", "/dev/zero"], "not a regular file"),
    (["run", "--motor", "{fifo}"], "not a regular file"),  # opening it waited for a writer
    (["run", "--tuning", "{fifo}"], "not a regular file"),
    (["run", "--tuning", "{utf16}"], "UTF-16"),
    (["run", "--tuning", "{binary}"], "not UTF-8"),
    (["run", "--tuning", "{deep}"], "nested too deeply"),
    # logs
    (["decode", "{blf}"], "not a readable log"),
    (["plot", "{blf}"], "not a readable log"),
    (["decode", ""], "a directory, not a log file"),
    (["decode", "{empty_log}"], "nothing decoded, no CAN frame in it"),
    (["decode", "{garbage_asc}"], "nothing decoded, no CAN frame in it"),
    (["decode", "{foreign_log}"], "nothing decoded, 2 frames read: 2 from other devices"),
    # outputs: refused before anything runs, never replacing what is not a regular file
    (["dbc", "--out", "{fifo}"], "not a regular file"),
    (["commission", "--out", "{fifo}"], "not a regular file"),
    (["sweep", "-s", "load_step", "-p", "L=0.5:1:2", "--out", "{dir_csv}"], "is a directory"),
    (["bench", "control", "--matrix", "--plot", "{trace_csv}"], "not a directory"),
    (["dump", "--out", "{same_csv}", "--log", "{same_csv}", "--duration", "1"], "one file"),
    # options
    (["dashboard", "--duration", "inf"], "--duration: not finite"),
    (["dashboard", "--bus-kwargs", "port=5", "--duration", "1"], "options of a bus"),
    (["run", "--i-max", "1e9"], "--i-max: must lie in 0.001..10000 A"),
    (["run", "--motor", "examples/motors/servo_48v_7pp.toml", "--i-max", "100"], "[limits]"),
    (["run", "--i-max", "30"], "not raise it"),  # Table 1 without a file: 20 A
    (["commission", "--seed", "-1"], "--seed: must be non-negative"),
    (["plot", "{trace_csv}", "--from", "-1"], "--from is seconds from the first row"),
    (["run", "--bus-kwargs", "port=1", "--speed", "10"], "the embedded ECU has none"),
    (["run", *UDP, "--bus-kwargs", "bogus=1"], "takes no option 'bogus'"),
    (["run", *UDP, "--bus-kwargs", "max_buffer=abc"], "takes no option 'max_buffer'"),
    (["run", *UDP, "--bus-kwargs", "receive_own_messages=maybe"], "expected bool"),
    (["run", *UDP, "--bus-kwargs", "hop_limit=999"], "must lie in 0..255"),
    (["sim", *UDP, "--bus-kwargs", "bogus=1", "--duration", "1"], "takes no option 'bogus'"),
]
"""Inputs each command once took to an internal error or accepted: one line, exit 2."""


@pytest.mark.parametrize(
    ("args", "words"), BAD_INPUT_TABLE, ids=[" ".join(a) for a, _ in BAD_INPUT_TABLE]
)
def test_bad_input_is_one_line_and_exit_2(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, args: list[str], words: str
) -> None:
    monkeypatch.chdir(ROOT)
    files = _bad_files(tmp_path)
    res = CliRunner().invoke(app, [a.format(**files) if a else a for a in args])
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    refused(res, words)
    if "{fifo}" in args:
        assert stat.S_ISFIFO(os.stat(files["fifo"]).st_mode)  # still the pipe, not replaced
    if "{same_csv}" in args:
        assert not Path(files["same_csv"]).exists()


SERVO = "examples/motors/servo_48v_7pp.toml"  # 3000 r/min, 15 A, k_t 0.1 N m/A
INDUSTRIAL = "examples/motors/industrial_600v_2pp.toml"  # 12 A, J 0.05 kg m^2
TURNS = ["--mode", "position", "--move-turns"]
LIMITS = ["--v-max-rpm", "1000", "--a-max-rpm-s", "2e4"]
MOVE = [*TURNS, "2", "--v-max-rpm", "1000", "--a-max-rpm-s"]

MOVE_FILE = """name = "short_move"
kind = "position_move"
duration = 0.1
events = [0.01]
[move]
turns = -1.5
v_max_rpm = 1000
a_max_rpm_s = 20000
"""
"""A move that arrives at 0.15 s, in a run of 0.1 s."""

MODE_INPUTS: list[tuple[list[str], list[str]]] = [
    # targets no run reaches
    ([*TURNS, "1e9", *LIMITS], ["duration", "3600 s"]),
    ([*MOVE, "2e4", "--v-max-rpm", "1e-9"], ["duration", "3600 s"]),
    ([*TURNS, "inf", *LIMITS], ["target", "finite"]),
    ([*MOVE, "2e4", "--duration", "0.05"], ["--duration 0.05 s", "before the move arrives"]),
    (["--scenario", "{short_move}"], ["short_move's duration of 0.1 s", "arrives at 0.15 s"]),
    (["--scenario", "{long_move}", "--duration", "0.1"], ["--duration 0.1 s", "arrives"]),
    (["--motor", SERVO, "--speed", "5000"], ["5000 r/min", "top speed of 3000 r/min"]),
    (["--motor", SERVO, "--speed", "-3500"], ["3500 r/min", "top speed"]),
    # NaN
    ([*TURNS, "nan", *LIMITS], ["target", "nan"]),
    ([*MOVE, "2e4", "--v-max-rpm", "nan"], ["v_max", "nan"]),
    ([*MOVE, "2e4", "--j-max-rpm-s2", "nan"], ["j_max", "nan"]),
    ([*MOVE, "2e4", "--following-error-max-turns", "nan"], ["following-error", "nan"]),
    (["--motor", "{nan_J}", "--speed", "100"], ["J", "not finite"]),
    # limits beyond the motor's own
    (["--motor", SERVO, *MOVE, "2e4", "--v-max-rpm", "4000"], ["4000 r/min", "3000 r/min"]),
    (["--motor", INDUSTRIAL, *MOVE, "5e4"], ["current limit of 12 A"]),
    (["--motor", SERVO, "--mode", "torque", "--torque-nm", "1.6"], ["k_t i_max", "1.496 N m"]),
    (["--motor", SERVO, "--mode", "torque", "--torque-nm", "1", "--i-max", "5"], ["0.4987 N m"]),
    # a position without the encoder's count
    (["--motor", "{no_counts}", *MOVE, "2e4"], ["counts_per_rev", "[encoder]"]),
    (["--motor", "{no_encoder}", *MOVE, "2e4"], ["counts_per_rev", "[encoder]"]),
]
"""Bad targets and limits of the modes: one line, exit 2, nothing on the bus."""


@pytest.mark.parametrize(("args", "words"), MODE_INPUTS, ids=[" ".join(a) for a, _ in MODE_INPUTS])
def test_bad_targets_and_limits_of_a_mode_energise_nothing(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    channel: tuple[str, can.BusABC],
    args: list[str],
    words: list[str],
) -> None:
    monkeypatch.chdir(ROOT)
    files = {
        "nan_J": GOOD.replace("J = 0.003", "J = nan"),
        "no_counts": GOOD.replace("counts_per_rev = 16384\n", ""),
        "no_encoder": GOOD.replace("[encoder]\ncounts_per_rev = 16384\noffset = 0.0\n", ""),
        "short_move": MOVE_FILE,
        "long_move": MOVE_FILE.replace("duration = 0.1", "duration = 0.3"),
    }
    paths = {}
    for key, text in files.items():  # an edit that missed would not be refused
        paths[key] = tmp_path / f"{key}.toml"
        paths[key].write_text(text, encoding="utf-8")
    name, bus = channel
    argv = ["run", *(a.format(**paths) for a in args), "-i", "virtual", "-c", name]
    refused(CliRunner().invoke(app, argv), *words)
    nothing_sent(bus)


def test_a_file_without_the_encoders_count_still_runs_a_speed(tmp_path: Path) -> None:
    """Velocity mode keeps the documented default of 16384 counts; position mode alone
    refuses to count turns in an assumed number of counts."""
    path = tmp_path / "motor.toml"
    path.write_text(GOOD.replace("counts_per_rev = 16384\n", ""), encoding="utf-8")
    res = CliRunner().invoke(
        app, ["run", "--motor", str(path), "--speed", "100", "--duration", "0.03"]
    )
    assert res.exit_code == 0, res.output
