"""The C firmware (`firmware/`) behind the simulated dome's pseudo-terminal, as the flashed binary.

`NativeFirmware(kind, ...)` runs `firmware/build/dome-host` (kind "host", the controller as a
POSIX process) or `firmware/build/dome-simavr` with `dome-avr.elf` (kind "avr", the ATmega2560
build in simavr) on a pseudo-terminal of its own, and offers the interface of
`simulators.firmware.Firmware` to `simulators.link.PtyLink`, which relays the host's bytes (with
line noise) to it. The binary reports its LED driver outputs and shutter lines as they change
(`L <us> <hex>`, `S <us> <hex>` on stdout); a shutter line that opens and closes again fires the
simulated cameras on that line with the light the LED drivers showed, after checking both
against the EXPOSE that was sent.
"""

import ctypes
import os
import re
import select
import signal
import subprocess
import tempfile
import threading
import time
import tty
from dataclasses import dataclass
from pathlib import Path

from acquisition.protocol import LineReader, parse_command, parse_reply
from btfcore.errors import InputError, ProtocolError

__all__ = ["FIRMWARE_KINDS", "NativeFirmware", "Trigger", "firmware_build", "missing_build"]

FIRMWARE_KINDS = ("python", "host", "avr")
#: The build folder of `make firmware`.
BUILD = Path(__file__).resolve().parents[1] / "firmware" / "build"
_BINARIES = {"host": ("dome-host",), "avr": ("dome-simavr", "dome-avr.elf")}
#: How far a measured shutter time may be from the commanded exposure: the host build is an ordinary
#: process (a loaded machine preempts it for tens of milliseconds: 19.8 ms seen on 2 shared cores);
#: simavr counts cycles (the 4-us clock and interrupts: -1..+8 us measured).
TIMING_TOLERANCE_US = {"host": 100_000, "avr": 50}
#: Longest wait for the binary's first `! BOOT` (simavr loads the ELF first).
START_TIMEOUT_S = 20.0


def firmware_build(kind):
    """Paths of the built binaries of `kind` ("host" or "avr")."""
    return [BUILD / name for name in _BINARIES[kind]]


def missing_build(kind):
    """None when the `kind` firmware is built, else a one-line reason."""
    absent = [p.name for p in firmware_build(kind) if not p.exists()]
    if absent:
        return f"the {kind} firmware is not built ({', '.join(absent)} missing in {BUILD}); run make firmware"
    return None


@dataclass(frozen=True)
class Trigger:
    """One opening of shutter lines: the LED channels on when they opened, the lines, the time held (us),
    and the EXPOSE sent last (light, us, camera or "ALL"; None if there was none)."""

    lights: frozenset
    lines: frozenset
    held_us: float
    commanded: tuple


class NativeFirmware:
    """The `kind` C firmware of a dome with `n_lights` and `n_cameras`; `fire(cameras, light, exposure_us)`
    is called for every shutter opening. `faults.reset_at_expose`: power-cycle the board instead of
    passing on the N-th EXPOSE frame (as the Python firmware's fault, which reboots when it arrives)."""

    def __init__(
        self, kind, n_lights, n_cameras, fire, *, layout=None, dome_id="simdome-1", watchdog_s=30.0, faults=None
    ):
        reason = missing_build(kind)
        if reason:
            raise InputError(reason)
        self.kind, self.n_lights, self.n_cameras = kind, n_lights, n_cameras
        self.reset_at_expose = faults.reset_at_expose if faults else 0
        self._fire = fire
        self.exposes_received = self.fired = self.rejected_frames = 0
        self.timing_errors = self.light_errors = 0
        self.triggers = []
        #: (board time in us, LED channels on) at every change of the LED driver outputs
        self.light_changes = []
        #: the harness's peak stack use of the AVR build, bytes (known after `close`)
        self.stack_peak = None
        self._lights, self._lines, self._opened = frozenset(), frozenset(), None
        self._held = set()
        self._n_lines = 0  # the board's shutter lines, from the width of its S reports
        self._last_expose = None
        self._lock = threading.Lock()
        self._master, self._slave = os.openpty()
        tty.setraw(self._master)
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        options = ["--uart", os.ttyname(self._slave), "--dome-id", dome_id, "--lights", str(n_lights)]
        options += ["--cameras", str(n_cameras), "--watchdog-ms", str(max(1, round(watchdog_s * 1000)))]
        if layout:
            options += ["--layout", layout]
        binaries = firmware_build(kind)
        command = [str(binaries[0]), *options] + (["--elf", str(binaries[1])] if kind == "avr" else [])
        self._stderr_text = ""
        self._stderr = tempfile.TemporaryFile()  # a pipe nobody reads could fill and stop the board
        self._process = subprocess.Popen(
            command, stdout=subprocess.PIPE, stderr=self._stderr, preexec_fn=_end_with_parent
        )
        os.set_blocking(self._process.stdout.fileno(), False)
        self._events = b""
        self._uart = LineReader()
        self._wait_for_boot()

    def _wait_for_boot(self):
        """The `! BOOT` of power-up goes to no host (a host clears its input when it opens the port)."""
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline and self._process.poll() is None:
            select.select(self.filenos(), [], [], 0.05)
            self._pump_events()
            for frame in self._read_uart():
                try:
                    if parse_reply(frame).body().startswith("! BOOT"):
                        return
                except ProtocolError:
                    continue
        self.close()
        error = self._stderr_text[-300:]
        raise InputError(f"the {self.kind} firmware did not boot within {START_TIMEOUT_S:.0f} s {error}".strip())

    # -- the interface of simulators.firmware.Firmware --------------------------------------------------
    def filenos(self):
        """File descriptors to wait on before `tick`."""
        return [self._master, self._process.stdout.fileno()]

    def handle(self, line):
        """Pass one line from the host to the board's UART; the replies come from `tick`."""
        try:
            command = parse_command(line)
        except ProtocolError:
            command = None
        if command is not None and command.verb == "EXPOSE":
            self.exposes_received += 1
            if self.exposes_received == self.reset_at_expose:
                self.reboot()
                return []
            self._last_expose = command.args
        try:
            os.write(self._master, line + b"\n")
        except BlockingIOError:
            pass  # the board's input is full: bytes lost, as a UART overrun loses them
        return []

    def tick(self):
        """Frames the board sent, after acting on its pin changes (which it made before replying)."""
        self._pump_events()
        return [frame + b"\n" for frame in self._read_uart()]

    def lights_on(self):
        """Indices of the LED channels the board drives now."""
        self._pump_events()
        return set(self._lights)

    def reboot(self):
        """Power-cycle the board (`! BOOT` follows)."""
        self._process.send_signal(signal.SIGUSR1)

    def close(self):
        if self._process.poll() is None:
            self._process.terminate()
            try:
                self._process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait()
        if not self._stderr.closed:
            self._stderr.seek(0)
            self._stderr_text = self._stderr.read().decode(errors="replace").strip()
            self._stderr.close()
            self._process.stdout.close()
            found = re.search(r"peak stack use (\d+) bytes", self._stderr_text)
            self.stack_peak = int(found.group(1)) if found else None
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    # -- the board's outputs ----------------------------------------------------------------------------
    def _read_uart(self):
        try:
            data = os.read(self._master, 4096)
        except (BlockingIOError, OSError):
            return []
        return self._uart.feed(data)

    def _pump_events(self):
        with self._lock:
            try:
                data = self._process.stdout.read1(65536) if self._process.poll() is None else b""
            except BlockingIOError:
                data = None
            if not data:
                return
            *lines, self._events = (self._events + data).split(b"\n")
            for line in lines:
                kind, _, rest = line.decode().partition(" ")
                if kind in ("L", "S"):
                    stamp, _, bits = rest.partition(" ")
                    if kind == "S":
                        self._n_lines = 4 * len(bits)
                    self._pins(kind, int(stamp), _bit_set(bits))

    def _pins(self, kind, stamp_us, on):
        if kind == "L":
            self._lights = on
            self.light_changes.append((stamp_us, on))
            return
        if on and not self._lines:
            self._opened = (stamp_us, self._lights)
            self._held = set()
        if self._opened:
            self._held |= on  # a board sets its lines port by port: a shot holds the union
        if not on and self._lines and self._opened:
            opened_us, lights = self._opened
            self._shot(lights, frozenset(self._held), stamp_us - opened_us)
            self._opened = None
        self._lines = on

    def _shot(self, lights, lines, held_us):
        commanded = self._last_expose
        self.triggers.append(Trigger(lights, lines, held_us, commanded))
        self.fired += 1
        exposure_us = round(held_us)
        light = min(lights) if len(lights) == 1 else None
        if commanded is not None:
            light_cmd, us_cmd = int(commanded[0]), int(commanded[1])
            if abs(held_us - us_cmd) <= TIMING_TOLERANCE_US[self.kind]:
                exposure_us = us_cmd  # the camera's exposure is set to the command; the line only times it
            else:
                self.timing_errors += 1
            if light_cmd not in lights:
                self.light_errors += 1
            light = light_cmd if light_cmd in lights else light
        cameras = [c for c in range(self.n_cameras) if _line_of(c, self.n_cameras, self._n_lines) in lines]
        if light is not None and cameras:
            self._fire(cameras, light, exposure_us)


def _end_with_parent():
    """In the child: on Linux, SIGTERM when the simulator dies (even by SIGKILL), so no board runs on orphaned."""
    try:
        ctypes.CDLL(None).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        pass  # not Linux: the board ends when its terminal's other side is closed and it writes


_PR_SET_PDEATHSIG = 1


def _bit_set(hex_text):
    data = bytes.fromhex(hex_text)
    return frozenset(8 * i + b for i, byte in enumerate(data) for b in range(8) if byte >> b & 1)


def _line_of(camera, n_cameras, n_lines):
    """Shutter line of a camera, as `dome_shutter_line` in firmware/src/dome.c."""
    return camera if n_cameras <= n_lines else camera * n_lines // n_cameras
