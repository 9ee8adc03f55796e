"""`DomeController`: the host side of the dome's serial protocol.

The controller *has* a port (opened with `serial.serial_for_url`, so a real
`/dev/tty*`, a pseudo-terminal and `loop://` all work) and speaks
`acquisition.protocol` over it:

- every command has a timeout and a bounded number of retries; a retry sends
  the same bytes with the same sequence number, and the firmware answers a
  repeated sequence number from its reply cache, so a retried EXPOSE never fires
  twice;
- each controller is one host session (protocol 2): `HELLO <session>` with a
  random name empties the firmware's reply cache, so the next capture on the same
  running dome, numbering its commands from 0 again, is executed, not answered
  from the last one's cache;
- a garbled reply is discarded and the command retried at once;
- `! BOOT` (the device reset) triggers a new HELLO and a re-sync of the lights
  the host had switched on; an idempotent command in flight is then sent again,
  an EXPOSE in flight raises `DeviceReset` because its outcome is unknown;
- `close()` (and leaving a `with` block, also after errors) switches all lights
  off and closes the port.
"""

import secrets
import time
from collections import Counter, deque
from dataclasses import dataclass

import serial

from acquisition.protocol import PROTOCOL_VERSION, SEQ_MODULUS, Command, Err, Event, LineReader, encode, parse_reply
from btfcore.directions import sampling
from btfcore.errors import DeviceError, DeviceReset, DeviceTimeout, ProtocolError

__all__ = ["DomeController", "DomeInfo", "DEFAULT_TIMEOUT_S", "DEFAULT_RETRIES", "EXPOSE_MARGIN_S"]

DEFAULT_TIMEOUT_S = 0.5
DEFAULT_RETRIES = 4
#: Added to the exposure time for an EXPOSE's timeout (flash recharge, camera latency).
EXPOSE_MARGIN_S = 1.0
#: A device that does not name its layout at HELLO is a Dome I (cameras and lights at its 151 positions).
DEFAULT_LAYOUT = "dome1"
_READ_TIMEOUT_S = 0.01
#: Commands that may simply be sent again after a device reset.
_IDEMPOTENT = {"HELLO", "PING", "LIGHT", "ALLOFF", "STATUS"}


@dataclass(frozen=True)
class DomeInfo:
    """What the device said at HELLO."""

    dome_id: str
    firmware: str
    protocol: int
    n_lights: int
    n_cameras: int
    layout: str

    def as_dict(self):
        return {
            "dome_id": self.dome_id,
            "firmware": self.firmware,
            "protocol": self.protocol,
            "n_lights": self.n_lights,
            "n_cameras": self.n_cameras,
            "layout": self.layout,
        }

    def directions(self):
        """(cameras (n_cameras, 3), lights (n_lights, 3)) unit directions of the dome's layout."""
        dirs = sampling(self.layout).directions
        if len(dirs) != self.n_cameras or len(dirs) != self.n_lights:
            raise DeviceError(
                f"the dome reports {self.n_cameras} cameras and {self.n_lights} lights, "
                f"but its layout {self.layout} has {len(dirs)} positions"
            )
        return dirs, dirs


class DomeController:
    """Open `url`, shake hands (HELLO) and offer the protocol's commands as methods.

    `stats` counts `commands`, `retries`, `garbled` (discarded frames), `stale`
    (replies to an earlier sequence number), `resets` and `faults` (`! FAULT` events).
    """

    def __init__(self, url, *, baudrate=115200, timeout_s=DEFAULT_TIMEOUT_S, retries=DEFAULT_RETRIES):
        self.url = url
        self.timeout_s, self.retries = timeout_s, retries
        self.stats = Counter()
        self.events = deque(maxlen=100)
        self.lights_on = set()
        self.info = None
        #: This host session's name, sent with every HELLO (64 random bits: two hosts never share one).
        self.session = secrets.token_hex(8).upper()
        self._seq = 0
        self._reader = LineReader()
        self._lines = deque()
        try:
            self._port = serial.serial_for_url(url, baudrate=baudrate, timeout=_READ_TIMEOUT_S, write_timeout=2)
        except (serial.SerialException, ValueError, OSError) as e:
            raise DeviceError(f"cannot open port {url}: {_reason(e)}; check --port (e.g. /dev/ttyUSB0)") from None
        try:
            self._port.reset_input_buffer()
            self.info = self.hello()
        except BaseException:
            self._port.close()
            raise

    # -- context --------------------------------------------------------------------------------------
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        """Switch every light off (best effort) and close the port; safe to call twice."""
        if not self._port.is_open:
            return
        try:
            self._transact("ALLOFF", retries=1)
            self.lights_on.clear()
        except (DeviceError, serial.SerialException, OSError):
            pass  # the port is closed below either way; the firmware's watchdog covers a dead link
        finally:
            self._port.close()

    # -- commands -------------------------------------------------------------------------------------
    def hello(self):
        """Handshake; returns `DomeInfo` or raises `DeviceError` if the other end is not a dome."""
        try:
            reply = self._transact("HELLO", self.session, handshake=True, refusal=True)
        except DeviceTimeout as e:
            raise DeviceError(
                f"no dome answered HELLO on {self.url} ({e}); is the controller on and the port right?"
            ) from None
        if isinstance(reply, Err) or reply.fields.get("proto") != str(PROTOCOL_VERSION):
            said = f"{reply.code} {reply.text}" if isinstance(reply, Err) else f"proto={reply.fields.get('proto')}"
            raise DeviceError(
                f"the dome on {self.url} does not speak protocol {PROTOCOL_VERSION} ({said}); "
                f"update its firmware (docs/protocol.md)"
            )
        try:
            return DomeInfo(
                reply.fields["dome"],
                reply.fields["fw"],
                int(reply.fields["proto"]),
                int(reply.fields["lights"]),
                int(reply.fields["cams"]),
                reply.fields.get("layout", DEFAULT_LAYOUT),
            )
        except (KeyError, ValueError):
            raise DeviceError(
                f"the device on {self.url} answered HELLO with {reply.fields}, not dome, fw, proto, lights, cams"
            ) from None

    def ping(self):
        return self._transact("PING")

    def light(self, index, on):
        """Switch one light on or off."""
        reply = self._transact("LIGHT", index, "ON" if on else "OFF")
        (self.lights_on.add if on else self.lights_on.discard)(index)
        return reply

    def all_off(self):
        reply = self._transact("ALLOFF")
        self.lights_on.clear()
        return reply

    def expose(self, light, exposure_us, camera="ALL"):
        """Fire `light` during an exposure of `exposure_us` of one camera index or "ALL"; returns the reply fields."""
        reply = self._transact("EXPOSE", light, int(exposure_us), camera, timeout_s=exposure_us / 1e6 + EXPOSE_MARGIN_S)
        return reply.fields

    def status(self):
        return self._transact("STATUS").fields

    def reset(self):
        """Reboot the device and wait for it (`! BOOT`), then shake hands again."""
        self._transact("RESET")
        deadline = time.monotonic() + 5 * self.timeout_s + 1
        while time.monotonic() < deadline:
            message = self._next_message(deadline)
            if isinstance(message, Event) and message.name == "BOOT":
                self.stats["resets"] += 1
                self._resync()
                return
        raise DeviceTimeout(f"the device on {self.url} did not report BOOT after RESET")

    # -- transport ------------------------------------------------------------------------------------
    def _next_seq(self):
        seq = self._seq
        self._seq = (self._seq + 1) % SEQ_MODULUS
        return seq

    def _transact(self, verb, *args, timeout_s=None, retries=None, handshake=False, refusal=False):
        """Send one command until its reply arrives; an `ERR` reply raises `DeviceError` (returned if `refusal`)."""
        self._handle_pending_events()
        timeout_s = self.timeout_s if timeout_s is None else timeout_s
        retries = self.retries if retries is None else retries
        command = Command(self._next_seq(), verb, tuple(str(a) for a in args))
        frame = encode(command)
        self.stats["commands"] += 1
        foreign = None
        for attempt in range(retries + 1):
            if attempt:
                self.stats["retries"] += 1
            self._write(frame)
            deadline = time.monotonic() + timeout_s
            while True:
                try:
                    message = self._next_message(deadline)
                except ProtocolError as e:
                    self.stats["garbled"] += 1
                    foreign = foreign or str(e)
                    break  # most likely our reply, damaged: ask again now
                if message is None:
                    break
                if isinstance(message, Event):
                    if message.name == "BOOT" and not handshake:
                        self.stats["resets"] += 1
                        self._resync()
                        if verb in _IDEMPOTENT:
                            return self._transact(verb, *args, timeout_s=timeout_s, retries=retries)
                        raise DeviceReset(
                            f"the dome rebooted during {verb} {' '.join(command.args)}; its outcome is unknown"
                        )
                    self._record_event(message)
                    continue
                if message.seq != command.seq:
                    self.stats["stale"] += 1
                    continue
                if isinstance(message, Err) and not refusal:
                    raise DeviceError(
                        f"the dome refused {verb} {' '.join(command.args)}: {message.code} {message.text}"
                    )
                return message
        if handshake and foreign is not None:
            raise DeviceError(f"the device on {self.url} does not speak the dome protocol: {foreign}")
        raise DeviceTimeout(f"no valid reply to {verb} within {timeout_s:.2f} s after {retries + 1} tries")

    def _write(self, frame):
        try:
            self._port.write(frame)
            self._port.flush()
        except (serial.SerialException, OSError) as e:
            raise DeviceError(f"writing to {self.url} failed: {_reason(e)}") from None

    def _next_message(self, deadline):
        """The next parsed frame before `deadline` (None on timeout); raises ProtocolError for a bad frame."""
        while not self._lines:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            try:
                data = self._port.read(max(1, self._port.in_waiting))
            except (serial.SerialException, OSError) as e:
                raise DeviceError(f"reading from {self.url} failed: {_reason(e)}") from None
            if data:
                self._lines.extend(self._reader.feed(data))
        return parse_reply(self._lines.popleft())

    def _handle_pending_events(self):
        """Before a command: act on anything the device said unprompted (a reset while idle)."""
        try:
            data = self._port.read(self._port.in_waiting) if self._port.in_waiting else b""
        except (serial.SerialException, OSError) as e:
            raise DeviceError(f"reading from {self.url} failed: {_reason(e)}") from None
        self._lines.extend(self._reader.feed(data))
        while self._lines:
            try:
                message = parse_reply(self._lines.popleft())
            except ProtocolError:
                self.stats["garbled"] += 1
                continue
            if isinstance(message, Event):
                if message.name == "BOOT" and self.info is not None:
                    self.stats["resets"] += 1
                    self._resync()
                else:
                    self._record_event(message)
            else:
                self.stats["stale"] += 1

    def _record_event(self, event):
        self.events.append(event)
        if event.name == "FAULT":
            self.stats["faults"] += 1

    def _resync(self):
        """After a reboot: handshake again and restore the lights the host had switched on."""
        self._lines.clear()
        self.info = self.hello()
        self._transact("ALLOFF", handshake=True)
        for light in sorted(self.lights_on):
            self._transact("LIGHT", light, "ON", handshake=True)


def _reason(error):
    text = str(error).strip() or type(error).__name__
    return text.splitlines()[0]
