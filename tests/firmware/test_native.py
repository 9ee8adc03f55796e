"""The C firmware (`firmware/`) as built: its pins recorded in simavr (and by the host build) against
the commands, the watchdog's time, and the ATmega2560 build's flash and RAM. Skipped with one line
where `make firmware` could not build it."""

import re
import subprocess
import time

import pytest

from acquisition.controller import DomeController
from acquisition.protocol import crc16_ccitt_false, parse_command, parse_reply
from btfcore.errors import ProtocolError
from simulators.link import PtyLink
from simulators.native import BUILD, TIMING_TOLERANCE_US, NativeFirmware, missing_build

N = 13
#: A watchdog short enough for a test; the board checks it every millisecond.
WATCHDOG_S = 0.2
#: The board's clock ticks in 1 ms; the host build, a process, may be scheduled late (TIMING_TOLERANCE_US).
WATCHDOG_SLACK_US = 3000
#: ATmega2560: 256 KiB flash, 8 KiB RAM; the build must use at most half of each.
AVR_FLASH, AVR_RAM = 262144, 8192


def _needs(kind):
    reason = missing_build(kind)
    if reason:
        pytest.skip(reason)


@pytest.fixture(params=["host", "avr"])
def board(request):
    """(firmware, link, fired) for a 13-light, 13-camera dome with a short watchdog."""
    _needs(request.param)
    fired = []
    firmware = NativeFirmware(request.param, N, N, lambda *shot: fired.append(shot), watchdog_s=WATCHDOG_S)
    with PtyLink(firmware) as link:
        yield firmware, link, fired


def test_leds_and_shutters_match_the_commanded_light_for_every_shot(board):
    firmware, link, fired = board
    with DomeController(link.port, timeout_s=0.3) as c:
        for light in range(N):
            c.expose(light, 1000 + 100 * light)
        for camera in (0, 7, 12):
            c.expose(camera, 700, camera)
    commanded = [(light, 1000 + 100 * light, set(range(N))) for light in range(N)]
    commanded += [(camera, 700, {camera}) for camera in (0, 7, 12)]
    assert len(firmware.triggers) == len(commanded)
    for trigger, (light, us, lines) in zip(firmware.triggers, commanded):
        assert trigger.lights == {light}, "exactly the commanded light is on while the shutters are open"
        assert trigger.lines == lines
        assert abs(trigger.held_us - us) <= TIMING_TOLERANCE_US[firmware.kind]
    assert firmware.light_errors == firmware.timing_errors == 0
    assert sorted(fired) == sorted((list(sorted(lines)), light, us) for light, us, lines in commanded)
    assert firmware.lights_on() == set()


def test_watchdog_switches_every_light_off_within_its_time_when_the_host_goes_silent(board):
    firmware, link, _ = board
    c = DomeController(link.port, timeout_s=0.3)
    for light in (0, 5, 12):
        c.light(light, True)
    assert firmware.lights_on() == {0, 5, 12}
    link._stop.set()  # the host (and the line) go silent; the board runs on
    link._thread.join()
    time.sleep(WATCHDOG_S + 0.3)
    assert firmware.lights_on() == set()
    slack_us = WATCHDOG_SLACK_US if firmware.kind == "avr" else TIMING_TOLERANCE_US["host"]  # a host process
    for light in (0, 5, 12):
        on_us = next(t for t, lights in firmware.light_changes if light in lights)
        off_us = next(t for t, lights in firmware.light_changes if t > on_us and light not in lights)
        assert WATCHDOG_S * 1e6 <= off_us - on_us <= WATCHDOG_S * 1e6 + slack_us, "board time, us"
    c.close()  # its ALLOFF finds no one: the lights were off already


def test_avr_build_uses_at_most_half_of_flash_and_ram():
    _needs("avr")
    sizes = subprocess.run(["avr-size", "-A", str(BUILD / "dome-avr.elf")], capture_output=True, text=True, check=True)
    section = {m[1]: int(m[2]) for m in re.finditer(r"^(\.\w+)\s+(\d+)", sizes.stdout, re.M)}
    flash = section[".text"] + section.get(".data", 0)
    static_ram = section.get(".data", 0) + section.get(".bss", 0) + section.get(".noinit", 0)
    firmware = NativeFirmware("avr", N, N, lambda *shot: None, watchdog_s=WATCHDOG_S)
    with PtyLink(firmware) as link:
        with DomeController(link.port, timeout_s=0.3) as c:
            c.light(3, True)
            c.expose(4, 500)
            c.status()
    assert firmware.stack_peak is not None
    assert flash <= AVR_FLASH // 2
    assert static_ram + firmware.stack_peak <= AVR_RAM // 2, (static_ram, firmware.stack_peak)


def _frame(body):
    return body.encode() + b"*%04X\n" % crc16_ccitt_false(body.encode())


#: Frames the firmware must ignore (no reply), as `acquisition.protocol` rejects them.
BAD_FRAMES = [
    b"1 PING\n",
    b"2 PING*12G4\n",
    b"3 PING*1234\n",
    _frame("4 PING").replace(b"PING", b"ping"),
    b"\xff5 PING*0000\n",
    b"6 PI\x01NG*0000\n",
    _frame("70000 PING"),
    _frame("-8 PING"),
    _frame("9 FLY"),
    _frame("10"),
    _frame("11  PING"),
    _frame(" 12 PING"),
    _frame("13 PING "),
    _frame("14 PI*NG"),
    b"15 " + b"x" * 300 + b"\n",
]


def test_the_c_framing_accepts_exactly_what_the_python_parser_accepts(board, rng):
    """Valid PINGs with distinct seq numbers, damaged copies of them and hand-made bad frames, sent back to back:
    the board answers exactly the sequence numbers `parse_command` accepts."""
    firmware, link, _ = board
    link._stop.set()  # talk to the board's UART directly, without the link's thread
    link._thread.join()
    frames = list(BAD_FRAMES)
    for seq in range(100, 160):
        frame = bytearray(_frame(f"{seq} PING"))
        if rng.random() < 0.5:
            frame[int(rng.integers(len(frame) - 1))] = int(rng.integers(0, 256))
        frames.append(bytes(frame).replace(b"\n", b"#", frame.count(b"\n") - 1))
    accepted = set()
    for frame in frames:
        try:
            accepted.add(parse_command(frame.rstrip(b"\n")).seq)
        except ProtocolError:
            pass
    for frame in frames:
        firmware.handle(frame.rstrip(b"\n"))
    replied, deadline = [], time.monotonic() + 5
    while time.monotonic() < deadline and len(replied) < len(accepted):
        time.sleep(0.05)
        replied += [parse_reply(f).seq for f in firmware.tick()]
    time.sleep(0.2)
    replied += [parse_reply(f).seq for f in firmware.tick()]
    assert 20 < len(accepted) < len(frames)
    assert sorted(replied) == sorted(accepted)
