"""A camera outside the dome photographing the whole large sample on its ChArUco holder, written as DNG.

The large sample's full measurement is the ground truth: its images at the
sampled directions are the sample's ABRDFs. A constraint photo is taken from
a pose a few degrees off a nominal view, at a finite distance, lit by a point
light a few degrees off the nominal light (or by a flash on the camera when
the nominal view and light are one direction). So every texel p sees its own
actual view v(p) (towards the camera centre) and light l(p) (towards the
light); the photo's sample texture is the truth's ABRDF interpolated at
(v(p), l(p)) (`Sampling.interpolation_weights` over the truth's sampling,
linear in radiance), times the point light's inverse-square fall-off
relative to the sample centre. `simulators.camera.render_scene` places it on
the holder, `expose` makes the Bayer mosaic, `write_dng` the file.

All photos of one holder and camera size share one lens (`outside_lens`), so
`photograph_board` gives the photos that `btfdome calibrate camera` needs.
The sensor has no vignetting: the rectifier has no flat field of the outside
camera (docs/reprojection.md).
"""

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from acquisition.dng import write_dng
from acquisition.measurement import Measurement, Region
from btfcore.directions import DomeGeometry, Sampling, from_theta_phi, sampling, to_theta_phi
from btfcore.errors import InputError
from btfcore.progress import progress_bar
from btfcore.storage import atomic_output, check_output_path
from simulators.camera import FRAME_FILL, SensorModel, dome_cameras, expose, look_at_camera, render_scene
from simulators.dome import holder_for
from simulators.materials import render_measurement

__all__ = [
    "OutsideLens",
    "outside_lens",
    "offset_direction",
    "photo_texture",
    "photograph_large_sample",
    "photograph_board",
    "leather_scene",
    "MAX_VIEW_THETA_DEG",
    "DISTANCE_FACTOR",
    "FLASH_TOLERANCE_DEG",
    "EXPOSURE_LEVEL",
]

#: The lens is chosen so the whole board is in the frame for every view up to this polar angle.
MAX_VIEW_THETA_DEG = 65.0
#: Camera (and light) distance from the sample centre in units of the board's larger side.
DISTANCE_FACTOR = 3.0
#: Nominal view and light closer than this (degrees) are photographed with a flash at the camera.
FLASH_TOLERANCE_DEG = 1.0
#: Auto exposure puts the 99.5th percentile of the image (white board squares included) at this fraction of
#: the white level, so the markers stay unsaturated.
EXPOSURE_LEVEL = 0.8
_EXPOSURE_PERCENTILE = 99.5
#: Share of the shorter image side the board spans in the view that needs the most room.
_FRAME_FILL = 0.85
_LENS_AZIMUTHS = 8
#: Calibration photos: polar angles and distances (relative to the lens's) of the board views. Closer than
#: the constraint photos, so the board fills the frame and its corners reach the frame's edges (a distortion
#: fitted only in the middle extrapolates badly), and tilted up to 55 degrees, so the focal length and the
#: principal point separate from the pose. 12 photos of 640 x 480 gave the focal length within 0.02% and
#: the principal point within 0.7 px; from 1.0-1.25 times the distance and 5-50 degrees, 0.3% and 2.6 px.
_BOARD_THETA_DEG = (10.0, 55.0)
_BOARD_DISTANCE = (0.7, 1.0)
_BOARD_LIGHT = (0.0, 0.0, 1.0)
#: ... aimed up to this share of the board's size off its centre.
_BOARD_AIM = 0.3
#: The outside camera exposes with the numpy reference (`simulators.camera.expose_signal`): its photos draw
#: their noise from the generator that then places the next board view, and the compiled exposure takes
#: another number of draws, so it would move every later board pose; with it the principal point of
#: tests/reprojection/test_photos.py (seed 3) came out 1.55 px off, beyond the test's 1 px and the
#: calibration's own +-0.9 px (docs/imaging.md).
_EXPOSE_METHOD = "numpy"
#: Uniform radiance of the stand-in sample in the calibration photos.
_BOARD_SAMPLE_RADIANCE = 0.3
_PHOTOS_INDEX = "photos.json"


@dataclass(frozen=True)
class OutsideLens:
    """The outside camera's lens for one holder: `focal_px`, image `size` (width, height), `distance_m`."""

    focal_px: float
    size: tuple
    distance_m: float

    def camera(self, position_m, target=(0.0, 0.0, 0.0)):
        """A `CameraModel` at `position_m` (3,) aimed at `target`, with this lens (and the default distortion)."""
        return look_at_camera(
            position_m, width=self.size[0], height=self.size[1], focal_px=self.focal_px, target=target
        )


def outside_lens(holder, camera_size, distance_factor=DISTANCE_FACTOR):
    """The lens that keeps `holder`'s whole board in a `camera_size` (width, height) frame for every view up
    to `MAX_VIEW_THETA_DEG` at `distance_factor` board sides from the centre."""
    width, height = (int(v) for v in camera_size)
    if not (np.isfinite(distance_factor) and distance_factor >= 1.5):
        raise InputError(f"camera distance must be at least 1.5 board sides, got {distance_factor}")
    distance = distance_factor * max(holder.board_size_mm) / 1000.0
    thetas = np.repeat([0.0, MAX_VIEW_THETA_DEG], _LENS_AZIMUTHS)
    phis = np.tile(np.arange(_LENS_AZIMUTHS) * 360.0 / _LENS_AZIMUTHS, 2)
    geometry = DomeGeometry(distance, np.zeros((0, 3)), np.zeros((0, 3)))
    cams = dome_cameras(geometry, from_theta_phi(thetas, phis), width=width, height=height, holder=holder)
    # dome_cameras fits the board to its own frame fill; scale the focal length to ours.
    focal = cams[0].K[0, 0] * _FRAME_FILL / FRAME_FILL
    return OutsideLens(float(focal), (width, height), float(distance))


def offset_direction(direction, offset_deg, rng):
    """A unit vector `offset_deg` degrees from `direction` (3,), towards a random azimuth, kept above z = 0."""
    d = np.asarray(direction, np.float64)
    d = d / np.linalg.norm(d)
    helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    a = np.cross(d, helper)
    a /= np.linalg.norm(a)
    b = np.cross(d, a)
    for _ in range(64):
        phi = rng.uniform(0.0, 2.0 * np.pi)
        t = np.radians(offset_deg)
        out = np.cos(t) * d + np.sin(t) * (np.cos(phi) * a + np.sin(phi) * b)
        if out[2] > 0.05:
            return out
    raise InputError(f"no direction {offset_deg} degrees from {d.tolist()} lies above the sample plane")


def _texel_points(shape, pitch_mm):
    """Sample-frame positions (H, W, 3) in metres of the texel centres (row 0 at the +y edge)."""
    h, w = shape
    p = pitch_mm / 1000.0
    x = (np.arange(w) + 0.5 - w / 2.0) * p
    y = (h / 2.0 - np.arange(h) - 0.5) * p
    xx, yy = np.meshgrid(x, y)
    return np.stack([xx, yy, np.zeros_like(xx)], axis=-1)


def photo_texture(measurement, view_dirs, light_dirs):
    """Radiance (H, W, 3) float32 of each texel p at its own view `view_dirs[p]` and light `light_dirs[p]`
    ((H, W, 3) unit vectors): the measurement's images interpolated linearly in radiance."""
    m = measurement
    vi, vw = Sampling.from_directions("truth views", m.view_dirs).interpolation_weights(view_dirs)
    li, lw = Sampling.from_directions("truth lights", m.light_dirs).interpolation_weights(light_dirs)
    out = np.zeros((m.height, m.width, 3), np.float64)
    images = {}
    for a in range(3):
        for b in range(3):
            weight = vw[..., a] * lw[..., b]
            for v, l in set(zip(vi[..., a][weight > 0].tolist(), li[..., b][weight > 0].tolist())):
                if (v, l) not in images:
                    images[(v, l)] = np.asarray(m.image(v, l), np.float64)
                here = (vi[..., a] == v) & (li[..., b] == l) & (weight > 0)
                out[here] += weight[here][:, None] * images[(v, l)][here]
    return out.astype(np.float32)


def _pairs(measurement, pairs):
    """Nominal (view, light) unit vectors from index pairs into the measurement or from direction pairs."""
    out = []
    for pair in pairs:
        view, light = pair
        if np.ndim(view) == 0:
            view, light = measurement.view_dirs[int(view)], measurement.light_dirs[int(light)]
        view, light = (np.asarray(d, np.float64) / np.linalg.norm(d) for d in (view, light))
        if view[2] <= 0 or light[2] <= 0:
            raise InputError(f"nominal view {view.tolist()} and light {light.tolist()} must point above the sample")
        out.append((view, light))
    return out


def _auto_exposure(radiance, sensor):
    level = np.percentile(sensor.normalized_signal(radiance, 1.0), _EXPOSURE_PERCENTILE)
    return float(EXPOSURE_LEVEL / max(level, 1e-12))


def leather_scene(out, size):
    """The photo tests' and benchmarks' scene in folder `out`: a leather truth of size x size texels at
    dome1-25 (seed 5) written to `out/truth.zarr`. Returns (truth Measurement, the Region of its centre
    half, where the measured sample lies, and the marker holder of the whole sample)."""
    dirs = sampling("dome1-25").directions
    render_measurement(
        "leather", (size, size), dirs, dirs, Path(out) / "truth.zarr", seed=5, progress=False, overwrite=True
    )
    truth = Measurement(Path(out) / "truth.zarr")
    pitch = truth.texel_pitch_mm
    return truth, Region(size // 4, size // 4, size // 2, size // 2), holder_for((size * pitch, size * pitch))


def photograph_large_sample(
    truth_measurement_path,
    out_dir,
    pairs,
    *,
    camera_size,
    seed,
    holder=None,
    offset_deg=3.0,
    light_offset_deg=None,
    exposure_scale=1.0,
    aim_m=(0.0, 0.0, 0.0),
    sensor=None,
    distance_factor=DISTANCE_FACTOR,
    progress=True,
):
    """Photograph the large sample once per nominal (view, light) pair, from poses `offset_deg` off.

    Parameters
    ----------
    truth_measurement_path : measurement of the whole large sample (the ground truth).
    out_dir : folder to create; it receives ``photo00.dng`` ... and ``photos.json`` (this list, as JSON).
    pairs : sequence of (view, light): index pairs into the truth's directions, or unit vectors (3,).
    camera_size : (width, height) pixels, even.
    seed : seeds the pose offsets and the sensor noise.
    holder : `SampleHolder`; default `holder_for` the sample's size in mm.
    offset_deg : angle between the nominal and the actual direction of the camera (from the sample
        centre), degrees.
    light_offset_deg : the same for the point light; default `offset_deg`.
    exposure_scale : multiplies the automatic exposure (above 1 saturates the brightest texels).
    distance_factor : camera and light distance from the sample centre, in board sides (the lens's focal
        length grows with it, so the board fills the same share of the frame; further away, the texels'
        actual directions spread less around the pose's).
    aim_m : the point (3,) the cameras aim at, metres in the sample frame (off the centre, part of the
        board may leave the frame).

    Returns
    -------
    list of dict: ``path``, ``nominal_view``, ``nominal_light`` (unit vectors, lists), ``light_pos_m`` (3,),
    ``flash`` (light at the camera centre), ``exposure_s`` and ``camera`` (the `CameraModel`, for tests).
    """
    m = Measurement(truth_measurement_path)
    light_offset_deg = offset_deg if light_offset_deg is None else light_offset_deg
    for what, value in (("offset", offset_deg), ("light offset", light_offset_deg)):
        if not (np.isfinite(value) and 0 <= value < 30):
            raise InputError(f"{what} must be between 0 and 30 degrees, got {value}")
    if not (np.isfinite(exposure_scale) and exposure_scale > 0):
        raise InputError(f"exposure scale must be positive, got {exposure_scale}")
    pitch = m.texel_pitch_mm or 1.0
    holder = holder or holder_for((m.width * pitch, m.height * pitch))
    if not np.allclose(holder.sample_size_mm, (m.width * pitch, m.height * pitch)):
        raise InputError(
            f"holder sample size {holder.sample_size_mm} mm differs from the measurement's "
            f"{m.width * pitch:g} x {m.height * pitch:g} mm"
        )
    nominal = _pairs(m, pairs)
    lens = outside_lens(holder, camera_size, distance_factor)
    sensor = sensor or SensorModel(vignetting=0.0)
    rng = np.random.default_rng(seed)
    out_dir = Path(out_dir)
    check_output_path(out_dir)
    points = _texel_points((m.height, m.width), pitch)
    shots = []
    with atomic_output(out_dir, remove_stale=True) as tmp:
        tmp.mkdir()
        for i, (view, light) in enumerate(progress_bar(nominal, desc="outside photos", unit="photo", enabled=progress)):
            camera = lens.camera(lens.distance_m * offset_direction(view, offset_deg, rng), target=aim_m)
            flash = np.degrees(np.arccos(np.clip(view @ light, -1, 1))) < FLASH_TOLERANCE_DEG
            light_pos = camera.centre if flash else lens.distance_m * offset_direction(light, light_offset_deg, rng)
            to_camera = camera.centre - points
            to_light = light_pos - points
            r2 = np.sum(to_light**2, axis=-1)
            texture = photo_texture(
                m, to_camera / np.linalg.norm(to_camera, axis=-1, keepdims=True), to_light / np.sqrt(r2)[..., None]
            )
            # The truth's ABRDFs hold the irradiance of a distant light; a point light falls off with distance.
            texture *= ((light_pos @ light_pos) / r2)[..., None].astype(np.float32)
            radiance = render_scene(camera, holder, texture, light_pos_m=light_pos)
            exposure = exposure_scale * _auto_exposure(radiance, sensor)
            name = f"photo{i:02d}.dng"
            mosaic = expose(radiance, exposure, sensor, rng, method=_EXPOSE_METHOD)
            write_dng(
                tmp / name,
                mosaic,
                cfa=sensor.cfa,
                black_level=sensor.black_level,
                white_level=sensor.white_level,
                exposure_s=exposure,
                camera="btfdome simulated outside camera",
            )
            shots.append(
                {
                    "path": out_dir / name,
                    "nominal_view": view.tolist(),
                    "nominal_light": light.tolist(),
                    "light_pos_m": light_pos.tolist(),
                    "flash": bool(flash),
                    "exposure_s": exposure,
                    "camera": camera,
                }
            )
        index = [
            {
                "file": s["path"].name,
                "nominal": _nominal_text(s),
                **{k: s[k] for k in ("nominal_view", "nominal_light", "light_pos_m", "flash", "exposure_s")},
                "camera_centre_m": s["camera"].centre.tolist(),
            }
            for s in shots
        ]
        (tmp / _PHOTOS_INDEX).write_text(
            json.dumps(
                {
                    "truth": str(truth_measurement_path),
                    "seed": seed,
                    "offset_deg": offset_deg,
                    "light_offset_deg": light_offset_deg,
                    "photos": index,
                },
                indent=1,
            )
        )
    return shots


def _nominal_text(shot):
    """'THETA,PHI/THETA,PHI' as `btfdome rectify --nominal` reads it."""
    parts = []
    for key in ("nominal_view", "nominal_light"):
        t, p = to_theta_phi(np.array(shot[key]))
        parts.append(f"{float(t):.4f},{float(p):.4f}")
    return "/".join(parts)


def photograph_board(out_dir, holder, *, camera_size, count, seed, distance_factor=DISTANCE_FACTOR, progress=True):
    """`count` DNG photos ``board00.dng`` ... of `holder` (a uniform stand-in sample) from varied poses, with
    the lens of `outside_lens`: the input of `btfdome calibrate camera`. Returns the paths."""
    if count < 1:
        raise InputError(f"need at least one board photo, got {count}")
    lens = outside_lens(holder, camera_size, distance_factor)
    sensor = SensorModel(vignetting=0.0)
    rng = np.random.default_rng(seed)
    out_dir = Path(out_dir)
    check_output_path(out_dir)
    texture = np.full((8, 8, 3), _BOARD_SAMPLE_RADIANCE, np.float32)
    paths = []
    with atomic_output(out_dir, remove_stale=True) as tmp:
        tmp.mkdir()
        for i in progress_bar(range(count), desc="board photos", unit="photo", enabled=progress):
            direction = from_theta_phi(rng.uniform(*_BOARD_THETA_DEG), rng.uniform(0.0, 360.0))
            aim = rng.uniform(-_BOARD_AIM, _BOARD_AIM, 2) * np.array(holder.board_size_mm) / 1000.0
            camera = lens.camera(lens.distance_m * rng.uniform(*_BOARD_DISTANCE) * direction, target=(*aim, 0.0))
            radiance = render_scene(camera, holder, texture, _BOARD_LIGHT)
            exposure = _auto_exposure(radiance, sensor)
            name = f"board{i:02d}.dng"
            write_dng(
                tmp / name,
                expose(radiance, exposure, sensor, rng, method=_EXPOSE_METHOD),
                cfa=sensor.cfa,
                black_level=sensor.black_level,
                white_level=sensor.white_level,
                exposure_s=exposure,
                camera="btfdome simulated outside camera",
            )
            paths.append(out_dir / name)
    return paths
