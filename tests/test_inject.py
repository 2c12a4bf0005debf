"""The sans-I/O injector and the --inject parser: every kind, reproducible from the seed."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from can_protocol import (
    LAYOUTS,
    Feedback,
    Receiver,
    Rejection,
    Transmitter,
    decode,
)
from can_protocol.e2e import protect
from sim_backend.inject import (
    COUNTED_KINDS,
    DelayLine,
    InjectionSpec,
    Injector,
    parse_injection,
)

PROTECTED = [layout for layout in LAYOUTS.values() if layout.e2e]


def frames(n: int = 200) -> list[tuple[int, bytes]]:
    tx = Transmitter(1)
    return [tx.encode(Feedback(1.0, -2.0, k % 16384)) for k in range(n)]


# -- the parser -------------------------------------------------------------------------------


def test_parse_every_kind() -> None:
    spec = parse_injection(
        [
            "loss=0.1",
            "corrupt=0.01",
            "garble=0.001",
            "duplicate=0.5",
            "delay_us=30",
            "jitter_us=20",
            "stall_after_s=1.5",
            "encoder_glitch=1e-4",
            "seed=7",
            "loss=0.2",  # a later option of a kind wins
        ]
    )
    assert spec == InjectionSpec(0.2, 0.01, 0.001, 0.5, 30.0, 20.0, 1.5, 1e-4, 7)
    assert spec.active and spec.on_frames
    assert not parse_injection([]).active
    only_glitch = parse_injection(["encoder_glitch=0.1"])
    assert only_glitch.active and not only_glitch.on_frames


@pytest.mark.parametrize(
    ("option", "names"),
    [
        ("los=0.1", ["unknown kind 'los'", "loss"]),
        ("loss", ["expected KIND=VALUE"]),
        ("loss=abc", ["'abc' is not a number"]),
        ("loss=1.5", ["loss=1.5", "[0, 1]"]),
        ("corrupt=-0.1", ["corrupt", "[0, 1]"]),
        ("delay_us=-3", ["delay_us", "non-negative"]),
        ("jitter_us=nan", ["jitter_us", "not finite"]),
        ("stall_after_s=-1", ["stall_after_s", "non-negative"]),
        ("seed=1.5", ["seed", "not an integer"]),
    ],
)
def test_parse_refuses_with_one_line_naming_the_option(option: str, names: list[str]) -> None:
    with pytest.raises(ValueError) as err:
        parse_injection([option])
    msg = str(err.value)
    assert "\n" not in msg
    for name in names:
        assert name in msg


# -- the injector ------------------------------------------------------------------------------


def run(
    spec: InjectionSpec, stream: int = 0
) -> tuple[list[list[tuple[float, tuple[int, bytes]]]], dict[str, int]]:
    inj = Injector(spec, stream)
    out = [inj.process(f, 1e-4 * k) for k, f in enumerate(frames())]
    return out, inj.injected


def test_reproducible_from_the_seed_and_streams_differ() -> None:
    spec = InjectionSpec(loss=0.1, corrupt=0.1, garble=0.05, duplicate=0.1, jitter_us=50, seed=3)
    assert run(spec) == run(spec)
    assert run(spec)[0] != run(InjectionSpec(**{**spec.__dict__, "seed": 4}))[0]
    assert run(spec, stream=1)[0] != run(spec, stream=2)[0]
    assert set(run(spec)[1]) == set(COUNTED_KINDS)


def test_no_injection_is_the_identity() -> None:
    out, counts = run(InjectionSpec())
    assert out == [[(1e-4 * k, f)] for k, f in enumerate(frames())]
    assert not any(counts.values())


def test_loss_drops_and_counts() -> None:
    out, counts = run(InjectionSpec(loss=0.25, seed=1))
    lost = sum(1 for o in out if not o)
    assert lost == counts["loss"] and 25 < lost < 80


def test_corrupt_flips_one_to_three_bits_and_every_corrupt_frame_fails_its_crc() -> None:
    original = frames()
    out, counts = run(InjectionSpec(corrupt=1.0, seed=2))
    flips = set()
    for (fid, data), o in zip(original, out, strict=True):
        ((_, (fid2, bad)),) = o
        assert fid2 == fid and len(bad) == len(data)
        n = sum(bin(a ^ b).count("1") for a, b in zip(data, bad, strict=True))
        flips.add(n)
        assert decode(fid, bad) is Rejection.CRC
    assert flips == {1, 2, 3} and counts["corrupt"] == len(original)


@settings(max_examples=300, deadline=None)
@given(
    index=st.integers(0, len(PROTECTED) - 1),
    seed=st.integers(0, 2**32),
    counter=st.integers(0, 15),
    node=st.integers(1, 15),
    raw=st.binary(min_size=8, max_size=8),
)
def test_corruption_of_any_protected_frame_is_a_crc_rejection(
    index: int, seed: int, counter: int, node: int, raw: bytes
) -> None:
    layout = PROTECTED[index]
    fid = layout.frame_id(node)
    frame = (fid, protect(fid, raw[: layout.dlc], counter))
    assert decode(*frame) is not Rejection.CRC
    ((_, (fid2, bad)),) = Injector(InjectionSpec(corrupt=1.0, seed=seed)).process(frame, 0.0)
    rx = Receiver(node)
    assert fid2 == fid and rx.receive(fid, bad) is None
    assert rx.rejected["crc"] == 1


def test_garble_replaces_the_payload_keeping_its_length() -> None:
    original = frames()
    out, counts = run(InjectionSpec(garble=1.0, seed=5))
    assert counts["garble"] == len(original)
    crc_rejected = sum(
        decode(f[0], o[0][1][1]) is Rejection.CRC for f, o in zip(original, out, strict=True)
    )
    assert all(len(o[0][1][1]) == len(f[1]) for f, o in zip(original, out, strict=True))
    assert crc_rejected >= len(original) - 5  # 1 in 256 random payloads has a valid CRC


def test_duplicate_sends_two_copies_and_the_second_is_a_counter_rejection() -> None:
    out, counts = run(InjectionSpec(duplicate=1.0, seed=1))
    assert counts["duplicate"] == len(out) and all(len(o) == 2 and o[0] == o[1] for o in out)
    rx = Receiver(1)
    for o in out[:20]:
        assert rx.receive(*o[0][1]) is not None
        assert rx.receive(*o[1][1]) is None
    assert rx.rejected["counter"] == 20


def test_delay_and_jitter_set_the_delivery_time() -> None:
    out, counts = run(InjectionSpec(delay_us=40, jitter_us=30, seed=1))
    late = [o[0][0] - 1e-4 * k for k, o in enumerate(out)]
    assert all(40e-6 <= d < 70e-6 + 1e-12 for d in late)
    assert max(late) - min(late) > 20e-6
    assert counts["delay_us"] == counts["jitter_us"] == len(out)


def test_stall_silences_the_node_from_its_time_on() -> None:
    inj = Injector(InjectionSpec(stall_after_s=0.01))
    out = [inj.process(f, 1e-4 * k) for k, f in enumerate(frames())]
    assert all(out[:100]) and not any(out[100:])
    assert inj.injected["stall_after_s"] == 100


def test_delay_line_releases_in_time_order_ties_in_arrival_order() -> None:
    line = DelayLine()
    for at, name in [(3.0, b"c"), (1.0, b"a"), (2.0, b"b1"), (2.0, b"b2")]:
        line.push(at, (1, name))
    assert line.pop_due(0.5) == []
    assert [f[1] for _, f in line.pop_due(2.0, inclusive=False)] == [b"a"]
    assert [f[1] for _, f in line.pop_due(2.0)] == [b"b1", b"b2"]
    assert len(line) == 1
