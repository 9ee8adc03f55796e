"""The simulated dome: firmware on a pseudo-terminal plus cameras that drop real RAW files.

`SimulatedDome(source, drop_dir, faults)` starts the firmware (`simulators.firmware`)
on a pseudo-terminal (`simulators.link`); every executed EXPOSE queues one shot
per fired camera, and a camera thread writes each shot's file into the camera's
hot folder `drop_dir/cam{index:03d}/`, atomically (hidden name, then rename), as
tethering software would. Shots come from a `ShotSource`:

- `RenderedShots`: a measurement (recorded or from `simulators.materials`) on a
  sample holder with ChArUco markers, photographed by `simulators.camera`
  (perspective, distortion, vignetting, noise, Bayer mosaic, 14-bit DNG);
- `RecordedShots`: a capture session (from a real dome or an earlier run); a
  fired (camera, light, exposure) is served by the recorded RAW file.

Faults (`DomeFaults.parse("garble=0.05,miss=0.02,reset=80,truncate=40,dead=3,lag=0.1,late=7,late_s=3")`):
line noise, missed triggers, a device reset at the N-th EXPOSE, truncated files,
cameras that never write, slow cameras and files that arrive late. The cameras
deliver in the order they were fired (one thread writes every file, as a camera
writes its files in order), so a late file delays the files after it.
"""

import os
import shutil
import time
import uuid
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from acquisition.cameras import camera_folder
from acquisition.measurement import Measurement
from acquisition.session import CaptureSession, sha256_file
from btfcore.directions import dome1_geometry, sampling, sampling_names
from btfcore.errors import InputError
from btfcore.worker import JobThread
from simulators.camera import SampleHolder, SensorModel, SimulatedCamera, dome_cameras
from simulators.firmware import Firmware, FirmwareFaults
from simulators.link import LinkFaults, PtyLink
from simulators.native import FIRMWARE_KINDS, NativeFirmware

__all__ = ["DomeFaults", "ShotSource", "RenderedShots", "RecordedShots", "SimulatedDome", "layout_of", "holder_for"]

#: The sample holder: a ChArUco board of 10 x 10 squares around the sample, markers 3/4 of a square.
HOLDER_SQUARES = (10, 10)
HOLDER_MARKER_FRACTION = 0.75


@dataclass
class DomeFaults:
    """Everything that can go wrong, for tests and demonstrations.

    garble, drop: per-frame probabilities of line noise and lost device frames;
    miss: per-camera probability of ignoring a trigger (no file);
    reset: the firmware reboots when the N-th EXPOSE arrives (0: never);
    truncate: ordinal numbers (1-based, over all files written) of files cut to half their size;
    dead: camera indices that never write a file;
    lag: seconds each file takes to be written after the cameras took up its trigger (a slow link);
    late: ordinal numbers of files (as truncate) that arrive `late_s` seconds later still;
    seed: for all random choices.
    """

    garble: float = 0.0
    drop: float = 0.0
    miss: float = 0.0
    reset: int = 0
    truncate: tuple = ()
    dead: tuple = ()
    lag: float = 0.0
    late: tuple = ()
    late_s: float = 0.0
    seed: int = 0

    _PROBABILITIES = ("garble", "drop", "miss")
    _SECONDS = ("lag", "late_s")

    @classmethod
    def parse(cls, spec):
        """'garble=0.05,miss=0.02,reset=80,truncate=40+90,dead=3,late=7,late_s=3' -> DomeFaults (empty: none)."""
        values = {}
        for item in filter(None, (spec or "").split(",")):
            key, eq, value = item.partition("=")
            key = key.strip()
            if not eq or key not in cls.__dataclass_fields__ or key.startswith("_"):
                raise InputError(
                    f"fault '{item}' is not NAME=VALUE with NAME one of garble, drop, miss, reset, truncate, dead, "
                    "lag, late, late_s, seed"
                )
            try:
                if key in cls._PROBABILITIES:
                    values[key] = float(value)
                    if not 0 <= values[key] < 1:
                        raise ValueError
                elif key in cls._SECONDS:
                    values[key] = float(value)
                    if not 0 <= values[key] < 3600:
                        raise ValueError
                elif key in ("truncate", "dead", "late"):
                    values[key] = tuple(int(v) for v in value.split("+"))
                else:
                    values[key] = int(value)
            except ValueError:
                raise InputError(
                    f"fault '{item}': bad value (probabilities in [0, 1), seconds in [0, 3600), counts whole numbers, "
                    "lists joined with +)"
                ) from None
        return cls(**values)


class ShotSource(ABC):
    """What the simulated cameras photograph. `layout` names the dome's sampling."""

    layout: str
    suffix: str = ".dng"

    @abstractmethod
    def write(self, camera, light, exposure_us, path, rng):
        """Write the RAW file of dome `camera` under dome `light` at `exposure_us` to `path`;
        return False if there is nothing to write (the camera then delivers nothing)."""


def layout_of(view_dirs, light_dirs):
    """The named sampling whose directions are both `view_dirs` and `light_dirs`; InputError otherwise."""
    for name in sampling_names():
        dirs = sampling(name).directions
        if all(d.shape == dirs.shape and np.allclose(d, dirs, atol=1e-6) for d in (view_dirs, light_dirs)):
            return name
    raise InputError(
        "the simulated dome needs a measurement whose views and lights are both one named "
        f"sampling ({', '.join(sampling_names())}); render one with btfdome material --sampling"
    )


def holder_for(sample_size_mm, squares=HOLDER_SQUARES):
    """A ChArUco holder of `squares` whose middle squares the sample covers, leaving two rings of squares
    free: a ChArUco corner is found from the markers on both sides of it, so the first ring alone gives none."""
    square_mm = float(np.ceil(max(sample_size_mm) / (min(squares) - 4)))
    return SampleHolder(
        sample_size_mm=sample_size_mm,
        squares=squares,
        square_mm=square_mm,
        marker_mm=HOLDER_MARKER_FRACTION * square_mm,
    )


class RenderedShots(ShotSource):
    """Photographs of a measurement on a ChArUco sample holder, by one simulated camera per view.

    With `flat_radiance`, a uniform reference of that radiance (a light panel, for flat-field
    calibration) lies where the sample is, in the measurement's size and geometry.
    """

    def __init__(self, measurement_path, *, camera_size=(320, 240), sensor=None, flat_radiance=None):
        m = self.measurement = Measurement(measurement_path)
        if flat_radiance is not None and not flat_radiance > 0:
            raise InputError(f"flat-field reference radiance must be positive, got {flat_radiance}")
        self.flat_radiance = flat_radiance
        self.layout = layout_of(m.view_dirs, m.light_dirs)
        pitch = m.texel_pitch_mm or 1.0
        self.holder = holder_for((m.width * pitch, m.height * pitch))
        width, height = camera_size
        models = dome_cameras(dome1_geometry(), m.view_dirs, width=width, height=height, holder=self.holder)
        sensor = sensor or SensorModel()
        self.cameras = [SimulatedCamera(f"cam{i:03d}", model, sensor, self.holder) for i, model in enumerate(models)]
        self._light_dirs = m.light_dirs
        #: camera -> (light, its site signal): the last scene each camera rendered (one float32 image each)
        self._signals = {}
        # load (or compile, in a fresh checkout) the compiled renderer now, not at the first trigger, whose
        # files would otherwise arrive seconds late
        self.cameras[0].render(np.zeros((2, 2, 3), np.float32), self._light_dirs[0])

    def write(self, camera, light, exposure_us, path, rng):
        # the brackets of a light follow one another: each camera's scene is rendered once for all of them
        light_seen, signal = self._signals.get(camera, (None, None))
        if light_seen != light:
            if self.flat_radiance is None:
                texture = self.measurement.image(camera, light)
            else:
                m = self.measurement
                texture = np.full((m.height, m.width, 3), self.flat_radiance, np.float32)
            signal = self.cameras[camera].signal(texture, self._light_dirs[light])
            self._signals[camera] = light, signal
        self.cameras[camera].write_exposure(signal, exposure_us / 1e6, path, rng)
        return True


class RecordedShots(ShotSource):
    """Serve the files of a recorded capture session by (dome camera, dome light, exposure)."""

    def __init__(self, session_folder):
        session = CaptureSession.resume(session_folder, lock=False)
        plan = session.plan
        self.layout = session.meta.get("dome", {}).get("layout") or "dome1"
        self.files = {}
        for entry in session.entries.values():
            key = (plan.cameras[entry["view"]], plan.lights[entry["light"]], int(entry["exposure_us"]))
            self.files[key] = session.folder / entry["file"]
        if not self.files:
            raise InputError(f"{session_folder} has no verified shots to serve")
        self.suffix = next(iter(self.files.values())).suffix

    def write(self, camera, light, exposure_us, path, rng):
        source = self.files.get((camera, light, int(exposure_us)))
        if source is None:
            return False
        shutil.copyfile(source, path)
        return True


class _CameraRig:
    """Queue shots as the firmware fires and write them on a thread, with camera faults."""

    def __init__(self, source, drop_dir, faults):
        self.source, self.drop_dir, self.faults = source, Path(drop_dir), faults
        self._rng = np.random.default_rng(faults.seed + 1)
        self.files_written = self.triggers_missed = self.files_truncated = 0
        self.errors = []  # a camera fault must not kill the simulated dome; kept for the tests
        #: every file written: (camera, light, exposure_us, file name, sha256), for tests that check what was taken
        self.written = []
        self._ordinal = 0
        self._jobs = JobThread("simulated-cameras", self._shoot, lambda e: self.errors.append(repr(e)))

    def fire(self, cameras, light, exposure_us):
        for camera in cameras:
            self._jobs.put(camera, light, exposure_us)

    def stop(self):
        self._jobs.close(timeout=30)

    def _shoot(self, camera, light, exposure_us):
        if camera in self.faults.dead or (self.faults.miss and self._rng.random() < self.faults.miss):
            self.triggers_missed += 1
            return
        folder = camera_folder(self.drop_dir, camera)
        folder.mkdir(parents=True, exist_ok=True)
        self._ordinal += 1
        name = f"IMG_{self._ordinal:05d}{self.source.suffix}"
        tmp = folder / f".{name}.{uuid.uuid4().hex[:6]}.partial"
        rng = np.random.default_rng([self.faults.seed, camera, light, exposure_us, self._ordinal])
        if not self.source.write(camera, light, exposure_us, tmp, rng):
            self.triggers_missed += 1
            return
        if self._ordinal in self.faults.truncate:
            size = tmp.stat().st_size
            os.truncate(tmp, size // 2)
            self.files_truncated += 1
        time.sleep(self.faults.lag + (self.faults.late_s if self._ordinal in self.faults.late else 0.0))
        self.written.append((camera, light, exposure_us, name, sha256_file(tmp)))
        os.replace(tmp, folder / name)
        self.files_written += 1


@dataclass
class SimulatedDome:
    """Firmware + pseudo-terminal + cameras. Use as a context manager; `port` is the device path.

    `firmware` chooses the controller: "python" (`simulators.firmware`), "host" or "avr" (the C
    firmware of `firmware/`, see `simulators.native`; its shutter lines trigger the cameras)."""

    source: ShotSource
    drop_dir: Path
    faults: DomeFaults = field(default_factory=DomeFaults)
    link_path: str = None
    firmware_kind: str = "python"

    def __post_init__(self):
        if self.firmware_kind not in FIRMWARE_KINDS:
            raise InputError(f"firmware {self.firmware_kind!r} is not one of {', '.join(FIRMWARE_KINDS)}")
        n = len(sampling(self.source.layout))
        Path(self.drop_dir).mkdir(parents=True, exist_ok=True)
        self.rig = _CameraRig(self.source, self.drop_dir, self.faults)
        firmware_faults = FirmwareFaults(reset_at_expose=self.faults.reset)
        if self.firmware_kind == "python":
            self.firmware = Firmware(n, n, self.rig.fire, layout=self.source.layout, faults=firmware_faults)
        else:
            self.firmware = NativeFirmware(
                self.firmware_kind, n, n, self.rig.fire, layout=self.source.layout, faults=firmware_faults
            )
        try:
            self.link = PtyLink(
                self.firmware, self.link_path, LinkFaults(self.faults.garble, self.faults.drop, self.faults.seed)
            )
        except BaseException:
            self.firmware.close()
            raise

    @property
    def port(self):
        return self.link_path or self.link.port

    def start(self):
        self.link.start()
        return self

    def stop(self):
        self.link.stop()
        self.rig.stop()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def stats(self):
        return {
            "exposes": self.firmware.exposes_received,
            "fired": self.firmware.fired,
            "files_written": self.rig.files_written,
            "triggers_missed": self.rig.triggers_missed,
            "files_truncated": self.rig.files_truncated,
            "frames_garbled": self.link.frames_garbled,
            "frames_dropped": self.link.frames_dropped,
            "camera_errors": list(self.rig.errors),
            **_native_stats(self.firmware),
        }


def _native_stats(firmware):
    """What the C firmware's recorded pins showed: shots whose LEDs or shutter time disagreed with the EXPOSE."""
    if not isinstance(firmware, NativeFirmware):
        return {}
    return {"light_errors": firmware.light_errors, "timing_errors": firmware.timing_errors}
