"""The dome controller's serial protocol: framing, CRC-16/CCITT-FALSE, parsing.

One frame is one ASCII line ``<body>*<crc>\\n``; ``crc`` is the CRC-16/CCITT-FALSE
of the body's bytes as 4 upper-case hex digits. Bodies:

- host command ``<seq> <VERB> [args...]``
- device reply ``<seq> OK [key=value...]`` or ``<seq> ERR <CODE> <text>``
- device event ``! <EVENT> [key=value...]``

Every malformed frame raises `ProtocolError` with the reason; nothing else
escapes on garbage input. `docs/protocol.md` is the reference for firmware authors.
"""

import binascii
import re
from dataclasses import dataclass, field

from btfcore.errors import ProtocolError

__all__ = [
    "MAX_FRAME_BYTES",
    "PROTOCOL_VERSION",
    "SEQ_MODULUS",
    "SESSION_TOKEN",
    "VERBS",
    "crc16_ccitt_false",
    "crc16_ccitt_false_reference",
    "Command",
    "Ok",
    "Err",
    "Event",
    "encode",
    "decode_body",
    "parse_command",
    "parse_reply",
    "LineReader",
]

#: Longest frame either side may send, terminator included; longer input is garbage.
MAX_FRAME_BYTES = 256
#: Version 2: `HELLO <session>` scopes the firmware's reply cache to one host session.
PROTOCOL_VERSION = 2
SEQ_MODULUS = 65536
#: A host session's name in `HELLO <session>`: 1 to 16 letters and digits.
SESSION_TOKEN = re.compile(r"[0-9A-Za-z]{1,16}")
VERBS = ("HELLO", "PING", "LIGHT", "ALLOFF", "EXPOSE", "STATUS", "RESET")

_TOKEN = re.compile(r"[!-~]+")  # printable ASCII without space
_KEY = re.compile(r"[a-z][a-z0-9_]*")
_CODE = re.compile(r"[A-Z][A-Z0-9_]*")
_CRC_HEX = re.compile(r"[0-9A-F]{4}")


def crc16_ccitt_false(data):
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor) of `data` bytes.

    The standard library's CRC-CCITT (`binascii.crc_hqx`) is this CRC when started at 0xFFFF.
    """
    return binascii.crc_hqx(data, 0xFFFF)


def crc16_ccitt_false_reference(data):
    """Bit-by-bit definition of the same CRC, the reference for `crc16_ccitt_false`."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


@dataclass(frozen=True)
class Command:
    """A host command: `seq` 0..65535, `verb` one of VERBS, `args` tokens."""

    seq: int
    verb: str
    args: tuple = ()

    def body(self):
        return " ".join([str(self.seq), self.verb, *map(str, self.args)])


@dataclass(frozen=True)
class Ok:
    """A successful reply with its `key=value` fields (values as text)."""

    seq: int
    fields: dict = field(default_factory=dict)

    def body(self):
        return " ".join([str(self.seq), "OK", *(f"{k}={v}" for k, v in self.fields.items())])


@dataclass(frozen=True)
class Err:
    """A refusal: `code` (e.g. BADARG), `text` a human reason."""

    seq: int
    code: str
    text: str = ""

    def body(self):
        return " ".join(filter(None, [str(self.seq), "ERR", self.code, self.text]))


@dataclass(frozen=True)
class Event:
    """An unsolicited device event: BOOT, FIRED, FAULT."""

    name: str
    fields: dict = field(default_factory=dict)

    def body(self):
        return " ".join(["!", self.name, *(f"{k}={v}" for k, v in self.fields.items())])


def encode(message):
    """The frame bytes of a Command, Ok, Err or Event, terminator included."""
    body = message.body()
    _check_body_text(body)
    raw = body.encode("ascii")
    frame = raw + b"*" + f"{crc16_ccitt_false(raw):04X}".encode() + b"\n"
    if len(frame) > MAX_FRAME_BYTES:
        raise ProtocolError(f"frame of {len(frame)} bytes is longer than {MAX_FRAME_BYTES}")
    return frame


def _check_body_text(body):
    if not body.isascii() or not body.isprintable() or "*" in body:
        raise ProtocolError(f"frame body {body[:40]!r} must be printable ASCII without '*'")


def decode_body(frame):
    """Check framing and CRC of one frame (bytes, with or without the final newline); return the body text."""
    if not isinstance(frame, (bytes, bytearray)):
        raise ProtocolError(f"a frame is bytes, not {type(frame).__name__}")
    if len(frame) > MAX_FRAME_BYTES:
        raise ProtocolError(f"frame of {len(frame)} bytes is longer than {MAX_FRAME_BYTES}")
    line = bytes(frame).removesuffix(b"\n").removesuffix(b"\r")
    if b"\n" in line:
        raise ProtocolError("more than one line in a frame")
    star = line.rfind(b"*")
    if star < 0:
        raise ProtocolError(f"no '*' before the checksum in {line[:40]!r}")
    raw, crc_text = line[:star], line[star + 1 :]
    try:
        crc_str = crc_text.decode("ascii")
        body = raw.decode("ascii")
    except UnicodeDecodeError:
        raise ProtocolError(f"non-ASCII bytes in frame {line[:40]!r}") from None
    if not _CRC_HEX.fullmatch(crc_str):
        raise ProtocolError(f"checksum {crc_str[:8]!r} is not 4 upper-case hex digits")
    actual = crc16_ccitt_false(raw)
    if int(crc_str, 16) != actual:
        raise ProtocolError(f"checksum mismatch: frame says {crc_str}, body gives {actual:04X}")
    if not body.isprintable():
        raise ProtocolError(f"control characters in frame body {body[:40]!r}")
    return body


def _seq(token):
    if not token.isdigit() or len(token) > 5 or int(token) >= SEQ_MODULUS:
        raise ProtocolError(f"sequence number {token[:8]!r} is not an integer 0..{SEQ_MODULUS - 1}")
    return int(token)


def _fields(tokens):
    fields = {}
    for token in tokens:
        key, eq, value = token.partition("=")
        if not eq or not _KEY.fullmatch(key) or not value:
            raise ProtocolError(f"field {token[:32]!r} is not key=value")
        if key in fields:
            raise ProtocolError(f"field {key!r} given twice")
        fields[key] = value
    return fields


def _tokens(body):
    tokens = body.split(" ")
    if any(not _TOKEN.fullmatch(t) for t in tokens):
        raise ProtocolError(f"empty field or bad spacing in {body[:40]!r}")
    return tokens


def parse_command(frame):
    """A host frame -> `Command`; `ProtocolError` if malformed (arguments are checked by the firmware)."""
    tokens = _tokens(decode_body(frame))
    if len(tokens) < 2:
        raise ProtocolError(f"command {tokens!r} lacks a verb")
    seq, verb = _seq(tokens[0]), tokens[1]
    if verb not in VERBS:
        raise ProtocolError(f"unknown verb {verb[:16]!r}; the protocol knows {', '.join(VERBS)}")
    return Command(seq, verb, tuple(tokens[2:]))


def parse_reply(frame):
    """A device frame -> `Ok`, `Err` or `Event`; `ProtocolError` if malformed."""
    body = decode_body(frame)
    if body.startswith("! "):
        tokens = _tokens(body[2:])
        if not _CODE.fullmatch(tokens[0]):
            raise ProtocolError(f"event name {tokens[0][:16]!r} is not upper-case")
        return Event(tokens[0], _fields(tokens[1:]))
    head, _, rest = body.partition(" ")
    seq = _seq(head)
    kind, _, rest = rest.partition(" ")
    if kind == "OK":
        return Ok(seq, _fields(_tokens(rest)) if rest else {})
    if kind == "ERR":
        code, _, text = rest.partition(" ")
        if not _CODE.fullmatch(code):
            raise ProtocolError(f"error code {code[:16]!r} is not upper-case")
        return Err(seq, code, text)
    raise ProtocolError(f"reply kind {kind[:16]!r} is neither OK nor ERR")


class LineReader:
    """Split a byte stream into frames; overlong runs without a newline are dropped as garbage.

    `feed(data)` returns the complete lines (bytes, newline stripped) in order, and
    the number of garbage lines discarded so far is `discarded`.
    """

    def __init__(self, max_bytes=MAX_FRAME_BYTES):
        self.max_bytes = max_bytes
        self._buffer = bytearray()
        self._skipping = False
        self.discarded = 0

    def feed(self, data):
        *lines, tail = bytes(data).split(b"\n")
        out = []
        for chunk in lines:
            if self._skipping:
                self._skipping = False
                self.discarded += 1
            else:
                out.append(bytes(self._buffer) + chunk)
            self._buffer.clear()
        if not self._skipping:
            self._buffer += tail
            if len(self._buffer) > self.max_bytes:
                self._buffer.clear()
                self._skipping = True
        return out
