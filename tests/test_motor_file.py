"""The motor file of docs/design.md: round trip, and one clear line for every bad value."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from drive.control import EncoderParams, InverterParams, MotorParams, RatedLimits
from drive.files import (
    MOTOR_RANGES,
    MotorFile,
    MotorFileError,
    default_dead_time,
    format_motor_file,
    load_motor_file,
    parse_motor_file,
)
from sim_backend.ecu import EcuConfig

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


def test_design_example_parses_to_table_1() -> None:
    mf = parse_motor_file(GOOD)
    assert mf.motor == MotorParams()
    assert mf.encoder == EncoderParams()


def within(key: str) -> st.SearchStrategy[float]:
    """Any value the file accepts for a [motor] key (its documented range)."""
    r = MOTOR_RANGES[key]
    return st.floats(min_value=r.lo, max_value=r.hi, allow_nan=False)


@given(
    R=within("R"),
    L_d=within("L_d"),
    L_q=within("L_q"),
    psi_f=within("psi_f"),
    J=within("J"),
    B=within("B"),
    p=st.integers(1, 100),
    cpr=st.integers(4, 1 << 20),
    offset=st.floats(-10, 10, allow_nan=False),
)
@example(  # L_d and L_q that differ below the written resolution: one L, stable on re-read
    R=1.0,
    L_d=1.0000000000000002e-06,
    L_q=1e-06,
    psi_f=0.1,
    J=1e-3,
    B=1e-4,
    p=4,
    cpr=4096,
    offset=0.0,
)
def test_round_trip(R, L_d, L_q, psi_f, J, B, p, cpr, offset) -> None:
    mf = MotorFile(MotorParams(R, L_d, L_q, psi_f, p, J, B), EncoderParams(cpr, offset))
    text = format_motor_file(mf, "commissioned\nby a test")
    back = parse_motor_file(text)
    assert format_motor_file(back, "commissioned\nby a test") == text  # rounding is stable
    m, b = mf.motor, back.motor
    for name in ("R", "L_d", "L_q", "psi_f", "J", "B"):
        assert getattr(b, name) == pytest.approx(getattr(m, name), rel=5e-6)
    assert (b.p, back.encoder.counts_per_rev) == (p, cpr)
    assert abs(back.encoder.offset - offset) <= 5e-7


def test_written_numbers_are_rounded_to_their_resolution() -> None:
    mf = parse_motor_file(GOOD)
    noisy = MotorFile(
        dataclasses.replace(mf.motor, R=0.28541730782044907, J=349.99999999999994e-5),
        EncoderParams(16384, 4.440892098500626e-16),
        mf.inverter,
        mf.limits,
    )
    text = format_motor_file(noisy)
    assert "R = 0.285417 " in text and "J = 0.0035 " in text and "offset = 0.0 " in text
    assert "e-16" not in text and "99999" not in text


@pytest.mark.parametrize(
    ("edit", "key"),
    [
        (("R = 2.857\n", ""), "R: missing"),
        (("R = 2.857", "R = 0"), "R: must be positive"),
        (("psi_f = 0.175", "psi_f = -0.1"), "psi_f: must be positive"),
        (("J = 0.003", 'J = "heavy"'), "J: not a number"),
        (("pole_pairs = 4", "pole_pairs = 4.5"), "pole_pairs: must be a whole number"),
        (("L = 8.5e-3", "L = nan"), "L: not finite"),
        (("B = 0.008", "B = true"), "B: not a number"),
        (("counts_per_rev = 16384", "counts_per_rev = 0"), "counts_per_rev: must be positive"),
        (("[motor]", "[motr]"), "motr: unknown key (allowed: motor, encoder"),
        (("[encoder]", "[motor]"), "not valid TOML"),
        (("B = 0.008", "B = 0.008\nK = 1"), "[motor] K: unknown key"),
        (("offset = 0.0", "offest = 0.0"), "[encoder] offest: unknown key"),
        (("R = 2.857", "R = 1e300"), "[motor] R: must lie in 0.0001..1000 ohm, got 1e+300"),
        (("J = 0.003", "J = 1e-300"), "[motor] J: must lie in 1e-08..1000 kg m^2"),
        (("L = 8.5e-3", "L = 1e-300"), "[motor] L: must lie in 1e-06..10 H"),
        (("counts_per_rev = 16384", "counts_per_rev = 1"), "counts_per_rev: must lie in 4..1"),
        (("counts_per_rev = 16384", "counts_per_rev = 1048577"), "4..1048576"),
        (("pole_pairs = 4", "pole_pairs = 101"), "pole_pairs: must lie in 1..100"),
        (("R = 2.857", "R = = 2"), "not valid TOML"),
    ],
)
def test_bad_values_name_the_key_in_one_line(edit: tuple[str, str], key: str) -> None:
    text = GOOD.replace(*edit)
    with pytest.raises(MotorFileError) as exc:
        parse_motor_file(text, "m.toml")
    message = str(exc.value)
    assert key in message
    assert message.startswith("m.toml: ")
    assert "\n" not in message


def test_an_empty_file_names_the_missing_table() -> None:
    with pytest.raises(MotorFileError, match=r"^m.toml: \[motor\]: missing table$"):
        parse_motor_file("", "m.toml")


def test_the_widest_encoder_is_accepted() -> None:
    text = GOOD.replace("counts_per_rev = 16384", f"counts_per_rev = {2**20}")
    assert parse_motor_file(text).encoder.counts_per_rev == 2**20


@pytest.mark.parametrize(
    ("content", "words"),
    [
        (b"\x00\x01\x02binary", "binary file"),
        (GOOD.encode("utf-16"), "UTF-16"),
        (b"R = \xe9\n", "not UTF-8"),
        (b"\xef\xbb\xbf" + GOOD.encode(), None),  # a UTF-8 byte-order mark is fine
    ],
)
def test_files_must_be_utf8_toml(tmp_path: Path, content: bytes, words: str | None) -> None:
    path = tmp_path / "m.toml"
    path.write_bytes(content)
    if words is None:
        assert load_motor_file(path).motor == MotorParams()
        return
    with pytest.raises(MotorFileError) as exc:
        load_motor_file(path)
    assert words in str(exc.value) and str(exc.value).startswith(str(path))
    assert "\n" not in str(exc.value)


def test_a_directory_or_a_missing_file_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(MotorFileError, match="is a directory"):
        load_motor_file(tmp_path)
    with pytest.raises(MotorFileError, match="cannot read"):
        load_motor_file(tmp_path / "nope.toml")


def test_general_case_with_separate_inductances() -> None:
    text = GOOD.replace("L = 8.5e-3", "L_d = 7e-3\nL_q = 9e-3")
    mf = parse_motor_file(text)
    assert (mf.motor.L_d, mf.motor.L_q) == (7e-3, 9e-3)


EXAMPLES = sorted((Path(__file__).parent.parent / "examples" / "motors").glob("*.toml"))


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_shipped_example_motors_load_and_round_trip(path: Path) -> None:
    mf = load_motor_file(path)
    assert mf.limits is not None
    assert parse_motor_file(format_motor_file(mf)) == mf


def test_inverter_and_limits_tables_are_optional_and_checked() -> None:
    base = "[motor]\nR = 1\nL = 1e-3\npsi_f = 0.1\npole_pairs = 4\nJ = 1e-3\nB = 1e-3\n"
    mf = parse_motor_file(base)
    # No t_dead: the default of the voltage class (540 V: an IGBT stage, 1.5 us).
    assert mf.inverter == InverterParams(t_dead=1.5e-6) and mf.limits is None
    mf = parse_motor_file(
        base + "[inverter]\nu_dc = 48\n[limits]\ni_max = 5\nspeed_max_rpm = 3e3\n"
    )
    assert mf.inverter.u_dc == 48.0 and mf.limits == RatedLimits(5.0, 3000.0)
    with pytest.raises(MotorFileError, match=r"\[inverter\] t_dead"):
        parse_motor_file(base + "[inverter]\nt_dead = -1e-6\n")
    with pytest.raises(MotorFileError, match=r"\[limits\] speed_max_rpm: missing"):
        parse_motor_file(base + "[limits]\ni_max = 5\n")


def test_the_simulated_ecu_supervises_the_drive_it_simulates() -> None:
    cfg = EcuConfig.sized_for(InverterParams(u_dc=48.0), RatedLimits(15.0, 3000.0))
    assert (cfg.u_dc_min, cfg.u_dc_max) == pytest.approx((35.52, 62.4))
    assert cfg.i_max == pytest.approx(26.25) and cfg.overspeed_rpm == pytest.approx(4000.0)
    assert EcuConfig.sized_for(InverterParams(), node_id=3).i_max == EcuConfig().i_max


@pytest.mark.parametrize(("u_dc", "t_dead"), [(24.0, 0.5e-6), (100.0, 0.5e-6), (540.0, 1.5e-6)])
def test_a_file_without_t_dead_gets_the_default_of_its_voltage_class(
    u_dc: float, t_dead: float
) -> None:
    base = "[motor]\nR = 0.1\nL = 1e-4\npsi_f = 0.01\npole_pairs = 7\nJ = 1e-4\nB = 1e-5\n"
    mf = parse_motor_file(base + f"[inverter]\nu_dc = {u_dc}\n")
    assert mf.inverter.t_dead == t_dead == default_dead_time(u_dc)
    assert not mf.t_dead_given
    given = parse_motor_file(base + f"[inverter]\nu_dc = {u_dc}\nt_dead = 0.0\n")
    assert given.inverter.t_dead == 0.0 and given.t_dead_given
    assert parse_motor_file(base).inverter.t_dead == 1.5e-6  # 540 V without [inverter]
    # A file written without t_dead says what is assumed, and reads back the same.
    text = format_motor_file(mf, dead_time_known=False)
    assert f"{t_dead:g} s is assumed" in text
    assert parse_motor_file(text).inverter == mf.inverter
