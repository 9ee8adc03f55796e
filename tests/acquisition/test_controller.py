"""Contract tests of DomeController over a real pseudo-terminal, run against every firmware:
the Python simulation, the C host build and the C ATmega2560 build in simavr (`firmware/`;
skipped with one line where `make firmware` could not build them)."""

import threading

import pytest

from acquisition.controller import DomeController
from acquisition.protocol import Err
from btfcore.errors import DeviceError, DeviceReset, DeviceTimeout
from simulators.firmware import Firmware, FirmwareFaults
from simulators.link import LinkFaults, PtyLink
from simulators.native import FIRMWARE_KINDS, NativeFirmware, missing_build

N_LIGHTS, N_CAMERAS = 13, 13
#: Short timeouts keep the fault tests quick; the firmware answers within milliseconds.
TIMEOUT_S = 0.15


class Dome:
    """A firmware of `kind` whose cameras only record which (camera, light, exposure) were fired."""

    def __init__(self, kind, link_faults=None, firmware_faults=None, watchdog_s=30.0):
        self.fired = []
        self.lock = threading.Lock()
        if kind == "python":
            self.firmware = Firmware(N_LIGHTS, N_CAMERAS, self._fire, faults=firmware_faults, watchdog_s=watchdog_s)
        else:
            self.firmware = NativeFirmware(
                kind, N_LIGHTS, N_CAMERAS, self._fire, faults=firmware_faults, watchdog_s=watchdog_s
            )
        self.link = PtyLink(self.firmware, faults=link_faults)

    def _fire(self, cameras, light, exposure_us):
        with self.lock:
            self.fired.extend((c, light, exposure_us) for c in cameras)


@pytest.fixture(params=FIRMWARE_KINDS)
def make_dome(request):
    """Dome(**options) of each firmware kind; stopped after the test."""
    reason = request.param != "python" and missing_build(request.param)
    if reason:
        pytest.skip(reason)
    domes = []
    yield lambda **options: domes.append(Dome(request.param, **options)) or domes[-1]
    for d in domes:
        d.link.stop()


@pytest.fixture
def dome(make_dome):
    d = make_dome()
    with d.link:
        yield d


def _controller(dome, **kw):
    return DomeController(dome.link.port, timeout_s=TIMEOUT_S, **kw)


def test_hello_reports_the_dome(dome):
    with _controller(dome) as c:
        assert c.info.n_lights == N_LIGHTS and c.info.n_cameras == N_CAMERAS
        assert c.info.dome_id == "simdome-1" and c.info.protocol == 2
        c.ping()


def test_lights_and_status(dome):
    with _controller(dome) as c:
        c.light(3, True)
        c.light(5, True)
        assert c.status()["lights_on"] == "3,5"
        c.light(3, False)
        assert c.status()["lights_on"] == "5"
    assert dome.firmware.lights_on() == set()  # leaving the block switched everything off


def test_lights_off_after_an_error_in_the_block(dome):
    with pytest.raises(RuntimeError):
        with _controller(dome) as c:
            c.light(2, True)
            raise RuntimeError("user code failed")
    assert dome.firmware.lights_on() == set()


def test_expose_fires_every_camera_once(dome):
    with _controller(dome) as c:
        fields = c.expose(4, 2000)
        assert fields["cams"] == str(N_CAMERAS)
        c.expose(5, 1000, camera=7)
    assert sorted(dome.fired) == sorted([(i, 4, 2000) for i in range(N_CAMERAS)] + [(7, 5, 1000)])


def test_a_second_host_session_is_executed_not_answered_from_the_cache(dome):
    """Both hosts number their commands from 0: the second one's EXPOSE must fire (protocol 2)."""
    for _ in range(2):
        with _controller(dome) as c:
            c.expose(3, 1000)
    assert sorted(dome.fired) == sorted([(i, 3, 1000) for i in range(N_CAMERAS)] * 2)


def test_a_version_1_device_is_refused_in_one_line():
    """A version-1 firmware refuses HELLO <session> (shown with the Python firmware, its HELLO of version 1)."""
    d = Dome("python")
    d.firmware._do_hello = lambda c: Err(c.seq, "BADARG", "HELLO takes 0 arguments, got 1")
    with d.link, pytest.raises(DeviceError, match="does not speak protocol 2 .*BADARG"):
        _controller(d)


def test_refused_command_is_a_typed_error(dome):
    with _controller(dome) as c:
        with pytest.raises(DeviceError, match="RANGE light 99"):
            c.light(99, True)
        with pytest.raises(DeviceError, match="RANGE exposure"):
            c.expose(0, 99_000_000)


def test_garbled_and_dropped_frames_are_retried_without_firing_twice(make_dome):
    d = make_dome(link_faults=LinkFaults(garble=0.2, drop=0.1, seed=4))
    with d.link:
        with DomeController(d.link.port, timeout_s=TIMEOUT_S, retries=12) as c:
            for light in range(N_LIGHTS):
                c.expose(light, 500)
            assert c.stats["retries"] > 0
    assert sorted(d.fired) == sorted((cam, light, 500) for light in range(N_LIGHTS) for cam in range(N_CAMERAS))
    assert d.link.frames_garbled > 0 and d.link.frames_dropped > 0


def test_a_reset_during_expose_resyncs_and_raises(make_dome):
    d = make_dome(firmware_faults=FirmwareFaults(reset_at_expose=2))
    with d.link:
        with _controller(d) as c:
            c.light(6, True)
            c.expose(1, 500)
            with pytest.raises(DeviceReset, match="rebooted during EXPOSE"):
                c.expose(2, 500)
            assert c.stats["resets"] == 1
            assert d.firmware.lights_on() == {6}  # the host's light state was restored
            c.expose(2, 500)  # the device works again
    assert [f for f in d.fired if f[0] == 0] == [(0, 1, 500), (0, 2, 500)]


def test_reset_command_waits_for_boot(dome):
    with _controller(dome) as c:
        c.light(1, True)
        c.reset()
        assert c.stats["resets"] == 1
        assert c.status()["lights_on"] == "1"


def test_an_idle_reset_is_noticed_before_the_next_command(dome):
    import time

    with _controller(dome) as c:
        dome.firmware.reboot()
        time.sleep(0.2)
        c.ping()
        assert c.stats["resets"] == 1


def test_watchdog_switches_a_forgotten_light_off(make_dome):
    import time

    d = make_dome(watchdog_s=0.05)
    with d.link:
        with _controller(d) as c:
            c.light(2, True)
            time.sleep(0.2)
            assert c.status()["lights_on"] == "none"
            assert c.stats["faults"] == 1


def test_unknown_port_is_a_one_line_error(tmp_path):
    with pytest.raises(DeviceError, match="cannot open port"):
        DomeController(str(tmp_path / "ttyUSB9"))


def test_a_device_that_echoes_is_not_a_dome():
    """loop:// sends our own HELLO back: the answer of a wrong device."""
    with pytest.raises(DeviceError, match="does not speak the dome protocol"):
        DomeController("loop://", timeout_s=TIMEOUT_S, retries=1)


def test_silent_device_times_out(make_dome):
    d = make_dome()
    d.link.start()
    port = d.link.port
    d.link._stop.set()  # the firmware stops answering, the pseudo-terminal stays open
    d.link._thread.join()
    try:
        with pytest.raises(DeviceError, match="no dome answered HELLO"):
            DomeController(port, timeout_s=0.05, retries=1)
    finally:
        d.link.stop()


def test_timeout_after_bounded_retries(dome):
    with _controller(dome) as c:
        dome.link._stop.set()
        dome.link._thread.join()
        with pytest.raises(DeviceTimeout, match="after 3 tries"):
            c._transact("PING", retries=2)
