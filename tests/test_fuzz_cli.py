"""Fuzz: options and input files of every command never give a traceback, and every exit code
is one of the table (0 completed, 2 bad input, 3 fault or unstable; 130 needs a signal).

Runs the console script's ``cli.main.main`` in process (with typer's CliRunner's isolated
streams) and few examples: each valid draw is a real (short) run.
"""

from __future__ import annotations

import signal
import sys
import tempfile
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from cli import interrupts
from cli.main import main
from drive.runtime import unique_virtual_channel

FUZZ = settings(
    max_examples=25,
    deadline=timedelta(seconds=60),
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,
)
"""Few examples, each bounded; derandomized, so that the suite is repeatable."""

BAD_NUMBERS = ["nan", "inf", "-inf", "-1", "0", "1e300", "-1e300", "1e-300", "abc", "", " "]
"""What a new user types where a number belongs."""

GOOD_NUMBERS = ["1", "2", "100", "2000"]
"""Valid for most options (every duration is drawn from ``SHORT`` instead)."""

SHORT = ["0.07", "1e-300"]
"""Valid durations that keep a run short."""

BAD_PATHS = ["", ".", "/", "/nonexistent/dir/x", "/dev/null/x", "/proc/version"]


@dataclass(frozen=True)
class Outcome:
    """What the console script did."""

    exit_code: int
    stdout: str
    stderr: str


def invoke(args: list[str]) -> Outcome:
    """``drive ARGS`` as the console script runs it, in this process."""
    saved = sys.argv
    code: int | str | None = None
    # ``main`` takes the signals for the rest of its process (and ignores them as it exits);
    # this process goes on to other tests, which need Ctrl-C as it was
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGALRM)}
    flags = [list(f) for f in (interrupts._installed, interrupts._started, interrupts._held)]
    with CliRunner().isolation() as streams:
        sys.argv = ["drive", *args]
        try:
            main()
        except SystemExit as exc:
            code = exc.code
        finally:
            sys.argv = saved
            for signum, handler in handlers.items():
                signal.signal(signum, handler)
            for flag, value in zip(
                (interrupts._installed, interrupts._started, interrupts._held), flags, strict=True
            ):
                flag[:] = value
            sys.stdout.flush()
            sys.stderr.flush()
        out, err = streams[0].getvalue().decode(), streams[1].getvalue().decode()
    assert isinstance(code, int), code
    return Outcome(code, out, err)


def check(res: Outcome) -> None:
    """No traceback, no internal error, an exit code of the table, one error line on bad
    input."""
    assert "Traceback" not in res.stderr and "internal error" not in res.stderr, res.stderr
    assert res.exit_code in (0, 2, 3), (res.exit_code, res.stderr)
    if res.exit_code == 2:
        errors = [line for line in res.stderr.splitlines() if line.startswith("error")]
        assert len(errors) == 1, res.stderr


def options(names: list[str], values: list[str]) -> st.SearchStrategy[list[str]]:
    """One to three options of ``names``, each with a value of ``values`` (a duration with one
    of ``BAD_NUMBERS`` or ``SHORT``)."""

    def pair(name: str) -> st.SearchStrategy[tuple[str, str]]:
        pool = BAD_NUMBERS + SHORT if "duration" in name else values
        return st.tuples(st.just(name), st.sampled_from(pool))

    pairs = st.sampled_from(names).flatmap(pair)
    return st.lists(pairs, min_size=1, max_size=3).map(lambda ps: [x for p in ps for x in p])


RUN_OPTIONS = [
    "--speed",
    "--duration",
    "--rate",
    "--seed",
    "--telemetry-decimation",
    "--node",
    "--peer-timeout",
    "--spin-us",
    "-b",
    "--data-bitrate",
]


@FUZZ
@given(opts=options(RUN_OPTIONS, BAD_NUMBERS + GOOD_NUMBERS))
def test_drive_run_options(opts: list[str]) -> None:
    # A short scenario first: options given later win.
    check(invoke(["run", "--scenario", "speed_step", "--duration", "0.06", *opts]))


@FUZZ
@given(
    opts=options(
        ["--rate", "--initial-speed", "--node", "--duration", "--seed", "--lockstep-timeout"],
        BAD_NUMBERS + GOOD_NUMBERS,
    )
)
def test_drive_sim_options(opts: list[str]) -> None:
    channel = unique_virtual_channel("fuzz")
    check(invoke(["sim", "-i", "virtual", "-c", channel, "--duration", "0.05", *opts]))


@FUZZ
@given(
    opts=options(["--duration", "--node", "-b", "--out", "--log", "-m"], BAD_NUMBERS + BAD_PATHS)
)
def test_drive_dump_options(opts: list[str]) -> None:
    channel = unique_virtual_channel("fuzz")
    check(invoke(["dump", "-i", "virtual", "-c", channel, "--duration", "0.05", *opts]))


@FUZZ
@given(
    command=st.sampled_from(
        [
            ["commission", "--out", "/nonexistent/m.toml"],
            ["bench", "control", "--scenario", "nope"],
            ["bench", "loop", "--no-realtime", "--repeats", "0"],
            ["sweep", "--scenario", "speed_step", "--local", "-p"],
            ["plot", "/nonexistent.csv"],
            ["dbc", "--node"],
        ]
    ),
    value=st.sampled_from(BAD_NUMBERS + BAD_PATHS),
    option=st.sampled_from(
        ["--rate", "--seed", "--node", "--duration", "--pole-pairs", "--max-current", "--out"]
    ),
)
def test_the_other_commands_refuse_bad_options(command: list[str], value: str, option: str) -> None:
    """Each base command is refused (bad input) whatever is added: nothing runs for long."""
    res = invoke([*command, value, option, value])
    check(res)
    assert res.exit_code == 2


MOTOR = {
    "motor": {"R": 2.857, "L": 8.5e-3, "psi_f": 0.175, "pole_pairs": 4, "J": 0.003, "B": 0.008},
    "encoder": {"counts_per_rev": 16384, "offset": 0.0},
    "inverter": {"u_dc": 540.0, "t_dead": 0.0},
    "limits": {"i_max": 20.0, "speed_max_rpm": 3000.0},
}

SCENARIO = {
    "": {"name": "fuzz", "duration": 0.06, "kind": "speed_step", "events": [0.05]},
    "speed_ref_rpm": {"points": [[0.0, 200.0], [0.05, 300.0]]},
    "tau_load": {"points": [[0.0, 0.0]]},
    "plant": {"L": 1.0},
}

TOML_VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(2**40), 2**40),
    st.sampled_from(["1e300", "1e-300", "nan", "-inf", "0", "-0.0", "true", '"x"', "[]", "{}"]),
)
"""A value as written in a TOML file."""


def toml_text(doc: dict[str, dict[str, object]]) -> str:
    lines = []
    for table, keys in doc.items():
        if table:
            lines.append(f"[{table}]")
        for k, v in keys.items():
            if isinstance(v, float):
                text = repr(v).replace("inf", "inf").replace("nan", "nan")
            elif isinstance(v, list):
                text = repr(v)
            else:
                text = str(v)
            lines.append(f"{k} = {text}")
    return "\n".join(lines) + "\n"


@st.composite
def mutated(draw: st.DrawFn, base: dict[str, dict[str, object]]) -> str:
    """The text of ``base`` with one key changed, added or removed, or bytes of no TOML."""
    doc = {t: dict(keys) for t, keys in base.items()}
    how = draw(st.sampled_from(["value", "unknown", "delete", "table", "junk"]))
    table = draw(st.sampled_from(sorted(doc)))
    keys = sorted(doc[table])
    if how == "value" and keys:
        doc[table][draw(st.sampled_from(keys))] = draw(TOML_VALUES)
    elif how == "unknown":
        doc[table]["bogus_key"] = 1
    elif how == "delete" and keys:
        del doc[table][draw(st.sampled_from(keys))]
    elif how == "table":
        doc["bogus_table"] = {"x": 1}
    elif how == "junk":
        return draw(st.text(max_size=40))
    return toml_text(doc)


@FUZZ
@given(text=mutated(MOTOR), command=st.sampled_from(["run", "sim"]))
def test_motor_files(text: str, command: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "motor.toml"
        path.write_text(text, encoding="utf-8")
        if command == "run":
            args = ["run", "--motor", str(path), "--speed", "100", "--duration", "0.02"]
        else:
            channel = unique_virtual_channel("fuzz")
            args = ["sim", "--motor", str(path), "-i", "virtual", "-c", channel]
            args += ["--duration", "0.05"]
        check(invoke(args))


@FUZZ
@given(text=mutated(SCENARIO))
def test_scenario_files(text: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scenario.toml"
        path.write_text(text, encoding="utf-8")
        # --duration bounds the run whatever the file says.
        check(invoke(["run", "--scenario", str(path), "--duration", "0.06"]))


@FUZZ
@given(data=st.binary(max_size=64) | st.text(max_size=64).map(str.encode))
def test_files_that_are_not_toml_or_csv(data: bytes) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "x.toml"
        path.write_bytes(data)
        check(invoke(["run", "--motor", str(path), "--speed", "1", "--duration", "0.01"]))
        check(invoke(["run", "--scenario", str(path)]))
        csv_path = path.with_suffix(".csv")
        csv_path.write_bytes(data)
        check(invoke(["plot", str(csv_path)]))
