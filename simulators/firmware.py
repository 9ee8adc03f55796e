"""Simulated dome controller firmware: speaks `acquisition.protocol`, independent of the transport.

`Firmware.handle(line)` takes one received line and returns the frames to send;
`Firmware.tick()` returns frames that are due without a command (the `! BOOT`
after a reset, watchdog faults). The firmware never executes a repeated
sequence number twice: the reply to each recent (seq, command) is cached and
sent again, so a retried EXPOSE does not fire twice. The cache belongs to one host
session (protocol 2): a `HELLO` naming another session empties it, so a new
host that numbers its commands from 0 again is obeyed, not answered from the cache.
"""

import time
from collections import OrderedDict
from dataclasses import dataclass

from acquisition.protocol import PROTOCOL_VERSION, SESSION_TOKEN, Err, Event, Ok, encode, parse_command
from btfcore import __version__
from btfcore.errors import ProtocolError

__all__ = ["Firmware", "FirmwareFaults", "PROTOCOL_VERSION", "REPLY_CACHE_SIZE", "MAX_EXPOSURE_US"]

#: How many recent replies are kept for repeated sequence numbers.
REPLY_CACHE_SIZE = 64
#: The longest exposure the firmware accepts (10 s).
MAX_EXPOSURE_US = 10_000_000
#: Time from RESET (or a fault reset) to the `! BOOT` event.
BOOT_DELAY_S = 0.05


@dataclass
class FirmwareFaults:
    """Faults the firmware itself injects: a device reset when the N-th EXPOSE arrives (0 = never)."""

    reset_at_expose: int = 0


class Firmware:
    """The controller of a dome with `n_lights` lights and `n_cameras` cameras.

    `layout` names the sampling (`btfcore.directions`) whose directions are the
    cameras' and lights' positions, reported at HELLO. `fire(cameras, light, exposure_us)` is called
    for every executed EXPOSE with the list of camera indices; it must not block for long (cameras deliver files on
    their own time). The light is on for the exposure (the firmware sleeps for it).
    """

    def __init__(
        self,
        n_lights,
        n_cameras,
        fire,
        *,
        layout=None,
        dome_id="simdome-1",
        watchdog_s=30.0,
        faults=None,
        clock=time.monotonic,
        sleep=time.sleep,
    ):
        self.n_lights, self.n_cameras = n_lights, n_cameras
        self.layout = layout
        self.dome_id = dome_id
        self.watchdog_s = watchdog_s
        self.faults = faults or FirmwareFaults()
        self._fire, self._clock, self._sleep = fire, clock, sleep
        self.exposes_received = 0
        self.fired = 0
        self.rejected_frames = 0
        self._boot_due = None
        self._boot()

    def _boot(self):
        self._cache = OrderedDict()
        self._session = None
        self._lights_on = {}
        self._booted_at = self._clock()

    # -- receiving ------------------------------------------------------------------------------------
    def handle(self, line):
        """One received line (bytes without newline) -> list of frames (bytes) to send."""
        if self._boot_due is not None:
            return []  # rebooting: input is lost, as on a real microcontroller
        try:
            command = parse_command(line)
        except ProtocolError:
            self.rejected_frames += 1
            return []  # a garbled command gets no reply; the host times out and retries the same seq
        if command.verb == "HELLO" and command.args[:1] != (self._session,) and _is_session(command.args):
            self._cache.clear()  # a new host session: its sequence numbers say nothing about the last one's
        key = command.seq
        cached = self._cache.get(key)
        if cached is not None and cached[0] == command:
            return [cached[1]]
        if command.verb == "EXPOSE":
            self.exposes_received += 1
            if self.exposes_received == self.faults.reset_at_expose:
                self._reset()
                return []
        reply = self._execute(command)
        frame = encode(reply)
        self._cache[key] = (command, frame)
        self._cache.move_to_end(key)
        while len(self._cache) > REPLY_CACHE_SIZE:
            self._cache.popitem(last=False)
        if command.verb == "RESET":
            self._reset()
        return [frame]

    def tick(self):
        """Frames due now without a command: `! BOOT` after a reset, watchdog faults."""
        now = self._clock()
        if self._boot_due is not None:
            if now < self._boot_due:
                return []
            self._boot_due = None
            self._boot()
            return [encode(Event("BOOT", {"dome": self.dome_id, "fw": __version__}))]
        frames = []
        for light, since in list(self._lights_on.items()):
            if now - since > self.watchdog_s:
                del self._lights_on[light]
                frames.append(encode(Event("FAULT", {"code": "WATCHDOG", "light": light})))
        return frames

    def _reset(self):
        self._lights_on = {}
        self._boot_due = self._clock() + BOOT_DELAY_S

    # -- the board, as tests and the link see it (the interface of simulators.native.NativeFirmware) ------
    def filenos(self):
        """Nothing to wait on: the firmware runs in the link's thread."""
        return []

    def lights_on(self):
        """Indices of the lights that are on now."""
        return set(self._lights_on)

    def reboot(self):
        """Power-cycle the board (`! BOOT` follows)."""
        self._reset()

    def close(self):
        """Power off: every light goes dark."""
        self._lights_on = {}

    # -- commands -------------------------------------------------------------------------------------
    def _execute(self, c):
        try:
            method = getattr(self, f"_do_{c.verb.lower()}")
            return method(c)
        except _BadArgument as e:
            return Err(c.seq, e.code, str(e))

    def _do_hello(self, c):
        _arity(c, 1)
        if not _is_session(c.args):
            raise _BadArgument("BADARG", f"session {c.args[0]} is not 1 to 16 letters and digits")
        self._session = c.args[0]
        fields = {
            "dome": self.dome_id,
            "fw": __version__,
            "proto": PROTOCOL_VERSION,
            "lights": self.n_lights,
            "cams": self.n_cameras,
            "session": self._session,
        }
        if self.layout:
            fields["layout"] = self.layout
        return Ok(c.seq, fields)

    def _do_ping(self, c):
        _arity(c, 0)
        return Ok(c.seq)

    def _do_light(self, c):
        _arity(c, 2)
        light = self._light(c.args[0])
        state = c.args[1]
        if state == "ON":
            self._lights_on.setdefault(light, self._clock())
        elif state == "OFF":
            self._lights_on.pop(light, None)
        else:
            raise _BadArgument("BADARG", f"state {state} is neither ON nor OFF")
        return Ok(c.seq, {"light": light, "state": state})

    def _do_alloff(self, c):
        _arity(c, 0)
        self._lights_on.clear()
        return Ok(c.seq)

    def _do_expose(self, c):
        _arity(c, 3)
        light = self._light(c.args[0])
        exposure_us = _integer(c.args[1], "exposure", 1, MAX_EXPOSURE_US)
        if c.args[2] == "ALL":
            cameras = list(range(self.n_cameras))
        else:
            cameras = [_integer(c.args[2], "camera", 0, self.n_cameras - 1)]
        self._sleep(exposure_us / 1e6)
        self._fire(cameras, light, exposure_us)
        self.fired += 1
        return Ok(c.seq, {"light": light, "us": exposure_us, "cams": len(cameras), "shot": self.fired})

    def _do_status(self, c):
        _arity(c, 0)
        on = ",".join(map(str, sorted(self._lights_on))) or "none"
        return Ok(
            c.seq, {"lights_on": on, "shots": self.fired, "uptime_ms": int(1000 * (self._clock() - self._booted_at))}
        )

    def _do_reset(self, c):
        _arity(c, 0)
        return Ok(c.seq, {"rebooting": 1})

    def _light(self, token):
        return _integer(token, "light", 0, self.n_lights - 1)


class _BadArgument(Exception):
    def __init__(self, code, text):
        super().__init__(text)
        self.code = code


def _is_session(args):
    return len(args) == 1 and SESSION_TOKEN.fullmatch(args[0]) is not None


def _arity(c, n):
    if len(c.args) != n:
        raise _BadArgument("BADARG", f"{c.verb} takes {n} arguments, got {len(c.args)}")


def _integer(token, what, low, high):
    if not token.isdigit():
        raise _BadArgument("BADARG", f"{what} {token} is not a whole number")
    value = int(token)
    if not low <= value <= high:
        raise _BadArgument("RANGE", f"{what} {value} is outside {low}..{high}")
    return value
