"""The simulated firmware's reply cache, frame by frame: scoped to one host session (protocol 2)."""

from acquisition.protocol import Command, Err, Ok, encode, parse_reply
from simulators.firmware import Firmware


def _firmware():
    fired = []
    return Firmware(4, 2, lambda cams, light, us: fired.append((light, us)), sleep=lambda s: None), fired


def _send(firmware, seq, verb, *args):
    return [parse_reply(f) for f in firmware.handle(encode(Command(seq, verb, args))[:-1])]


def test_a_retry_in_the_same_session_is_answered_from_the_cache():
    fw, fired = _firmware()
    _send(fw, 0, "HELLO", "A1")
    first = _send(fw, 1, "EXPOSE", "2", "100", "ALL")
    assert _send(fw, 1, "EXPOSE", "2", "100", "ALL") == first
    assert _send(fw, 2, "HELLO", "A1")[0].fields["session"] == "A1"  # the re-handshake after a BOOT keeps the cache
    assert _send(fw, 1, "EXPOSE", "2", "100", "ALL") == first
    assert fired == [(2, 100)]


def test_a_new_session_empties_the_cache():
    fw, fired = _firmware()
    for session in ("A1", "B2"):
        assert isinstance(_send(fw, 0, "HELLO", session)[0], Ok)
        assert _send(fw, 1, "EXPOSE", "2", "100", "ALL")[0].fields["shot"] == str(len(fired))
    assert fired == [(2, 100), (2, 100)]


def test_hello_without_a_valid_session_is_refused_and_keeps_the_cache():
    fw, fired = _firmware()
    _send(fw, 0, "HELLO", "A1")
    _send(fw, 1, "EXPOSE", "0", "100", "0")
    for args in ((), ("bad-name",), ("X" * 17,)):
        (reply,) = _send(fw, 7, "HELLO", *args)
        assert isinstance(reply, Err) and reply.code == "BADARG"
    _send(fw, 1, "EXPOSE", "0", "100", "0")
    assert fired == [(0, 100)]
