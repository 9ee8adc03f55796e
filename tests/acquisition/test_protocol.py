"""Framing, CRC and parsing of the dome protocol, including garbage input."""

import numpy as np
import pytest
import serial

from acquisition.protocol import (
    MAX_FRAME_BYTES,
    Command,
    Err,
    Event,
    LineReader,
    Ok,
    crc16_ccitt_false,
    crc16_ccitt_false_reference,
    encode,
    parse_command,
    parse_reply,
)
from btfcore.errors import ProtocolError

#: Random inputs for the CRC and garbage tests.
N_RANDOM = 300


def test_crc_check_value_and_reference(rng):
    assert crc16_ccitt_false(b"123456789") == 0x29B1  # the catalogued check value of CRC-16/CCITT-FALSE
    assert crc16_ccitt_false(b"") == 0xFFFF
    for _ in range(N_RANDOM):
        data = rng.integers(0, 256, int(rng.integers(0, 80))).astype(np.uint8).tobytes()
        assert crc16_ccitt_false(data) == crc16_ccitt_false_reference(data)


@pytest.mark.parametrize(
    "message",
    [
        Command(0, "HELLO", ("5EED0001",)),
        Command(65535, "EXPOSE", ("3", "33333", "ALL")),
        Ok(7, {"dome": "d1", "lights": "151"}),
        Ok(8),
        Err(9, "RANGE", "light 200 is outside 0..150"),
        Event("BOOT", {"fw": "1.0"}),
        Event("FIRED"),
    ],
)
def test_round_trip(message):
    frame = encode(message)
    assert frame.endswith(b"\n") and b"*" in frame
    parsed = parse_command(frame) if isinstance(message, Command) else parse_reply(frame)
    if isinstance(message, Command):
        assert parsed == message
    else:
        assert parsed.body() == message.body()


def test_documented_example_frame():
    assert encode(Command(1, "PING")) == b"1 PING*%04X\n" % crc16_ccitt_false(b"1 PING")


@pytest.mark.parametrize(
    "frame, reason",
    [
        (b"1 PING\n", "no '*'"),
        (b"1 PING*12G4\n", "4 upper-case hex"),
        (b"1 PING*1234\n", "checksum mismatch"),
        (b"1 PING*abcd\n", "4 upper-case hex"),
        (b"\xff PING*0000\n", "non-ASCII"),
        (b"x" * (MAX_FRAME_BYTES + 1), "longer than"),
    ],
)
def test_malformed_frames_say_why(frame, reason):
    with pytest.raises(ProtocolError, match=reason):
        parse_reply(frame)


def _framed(body):
    raw = body.encode()
    return raw + b"*" + b"%04X" % crc16_ccitt_false(raw) + b"\n"


@pytest.mark.parametrize(
    "body, reason",
    [
        ("70000 PING", "sequence number"),
        ("-1 PING", "sequence number"),
        ("1 FLY", "unknown verb"),
        ("1", "lacks a verb"),
        ("1  PING", "bad spacing"),
    ],
)
def test_malformed_commands(body, reason):
    with pytest.raises(ProtocolError, match=reason):
        parse_command(_framed(body))


@pytest.mark.parametrize(
    "body, reason",
    [
        ("1 MAYBE", "neither OK nor ERR"),
        ("1 OK lights", "key=value"),
        ("1 OK a=1 a=2", "twice"),
        ("1 ERR bad", "upper-case"),
        ("! boot", "upper-case"),
        ("x OK", "sequence number"),
    ],
)
def test_malformed_replies(body, reason):
    with pytest.raises(ProtocolError, match=reason):
        parse_reply(_framed(body))


def test_garbage_raises_only_protocol_errors(rng):
    good = encode(Ok(12, {"dome": "simdome", "lights": "13"}))
    for _ in range(N_RANDOM):
        frame = bytearray(good)
        for i in rng.integers(0, len(frame), int(rng.integers(1, 4))):
            frame[i] = int(rng.integers(0, 256))
        random_bytes = rng.integers(0, 256, int(rng.integers(0, 300))).astype(np.uint8).tobytes()
        for candidate in (bytes(frame), random_bytes):
            for parse in (parse_reply, parse_command):
                try:
                    parse(candidate)
                except ProtocolError:
                    pass


def test_line_reader_splits_and_drops_overlong_garbage():
    reader = LineReader(max_bytes=16)
    assert reader.feed(b"1 OK*") == []
    assert reader.feed(b"ABCD\n2 OK") == [b"1 OK*ABCD"]
    assert reader.feed(b"x" * 40) == []
    assert reader.feed(b"yy\n3 OK*0000\n") == [b"3 OK*0000"]
    assert reader.discarded == 1


def test_frames_survive_a_loopback_port():
    """loop:// is pyserial's own loopback: what is written comes back byte for byte."""
    port = serial.serial_for_url("loop://", timeout=0.1)
    frames = [encode(Command(i, "LIGHT", (str(i), "ON"))) for i in range(5)]
    port.write(b"".join(frames))
    reader = LineReader()
    lines = reader.feed(port.read(sum(map(len, frames))))
    assert [parse_command(line) for line in lines] == [Command(i, "LIGHT", (str(i), "ON")) for i in range(5)]
    port.close()
