"""Simulated dome cameras: perspective views of the sample holder, exposed on a Bayer sensor, saved as DNG.

The scene is the plane z = 0 of the sample frame (metres, sample centre at
the origin, z the surface normal): the sample's texels in the middle of a
ChArUco board, the board on a grey background. For each camera pixel the
renderer undoes the lens distortion, follows the ray to the plane and looks
up what lies there (the inverse map, so every pixel gets exactly one value and
nothing is splatted). The sensor then adds what a real one does: vignetting,
shot noise, read noise, quantization, a black level offset and clipping.
`docs/imaging.md` documents the models and the holder's coordinates.
"""

from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np

from acquisition.dng import CFA_PATTERNS, write_dng
from btfcore.errors import DataError, InputError
from simulators._noise_numba import expose_numba
from simulators._scene_numba import render_scene_numba
from simulators._threads import for_row_blocks, row_blocks
from simulators.materials import LIGHT_IRRADIANCE

__all__ = [
    "DEFAULT_DISTORTION",
    "FRAME_FILL",
    "CameraModel",
    "look_at_camera",
    "dome_cameras",
    "SensorModel",
    "site_signal",
    "expose_signal",
    "SampleHolder",
    "render_scene",
    "RENDER_METHODS",
    "EXPOSE_METHODS",
    "expose",
    "SimulatedCamera",
]

#: OpenCV (k1, k2, p1, p2, k3): a mild barrel distortion with a little decentring, as of a
#: real lens of long focal length (about a pixel at the corners of a 240x180 image).
DEFAULT_DISTORTION = (-0.2, 0.15, 0.0005, -0.0003, 0.0)
#: Share of the shorter image side the holder's board spans in the tightest view (default focal length).
FRAME_FILL = 0.9
#: Undistortion iterations: converged to far below a thousandth of a pixel for the distortions used here.
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-12)
#: Scene rendering solves the undistortion exactly at knots this far apart in normalized image coordinates
#: (about radians), bilinear between: the interpolation error grows with its square, 1e-4 px at f = 3800 px.
KNOT_SPACING = 1e-3
#: Board texture resolution relative to the camera's footprint: texels per supersampled pixel.
_BOARD_TEXELS_PER_PIXEL = 2.0
_MAX_BOARD_PX_PER_MM = 32.0
#: Fewest board texture pixels across a marker (OpenCV draws a 4x4 marker with its border in 6 cells).
_MIN_MARKER_PX = 24.0
_UP_HINT = np.array([0.0, 1.0, 0.0])
_UP_HINT_FALLBACK = np.array([0.0, 0.0, 1.0])
#: |cos| between the optical axis and +y above which +y cannot serve as the "up" hint.
_PARALLEL_COS = 0.999


def _read_only(array, shape, what):
    a = np.array(array, dtype=np.float64)
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise InputError(f"camera {what} must be finite with shape {shape}, got {a.shape}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class CameraModel:
    """A pinhole camera with OpenCV lens distortion and its pose.

    Attributes
    ----------
    width, height : int
        Image size in pixels (even, for the Bayer mosaic).
    K : (3, 3)
        Intrinsic matrix in pixels; pixel centres at integer coordinates.
    distortion : (5,)
        OpenCV k1, k2, p1, p2, k3.
    R, t : (3, 3), (3,)
        World (sample frame, metres) to camera: x_cam = R @ x_world + t, camera
        x right, y down, z forward (OpenCV convention).
    """

    width: int
    height: int
    K: np.ndarray = field(repr=False)
    distortion: np.ndarray = field(repr=False)
    R: np.ndarray = field(repr=False)
    t: np.ndarray = field(repr=False)

    def __post_init__(self):
        if int(self.width) < 2 or int(self.height) < 2 or int(self.width) % 2 or int(self.height) % 2:
            raise InputError(f"camera image size must be even and at least 2x2, got {self.width}x{self.height}")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        object.__setattr__(self, "K", _read_only(self.K, (3, 3), "K"))
        object.__setattr__(self, "distortion", _read_only(self.distortion, (5,), "distortion"))
        rotation = _read_only(self.R, (3, 3), "R")
        if not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-9) or np.linalg.det(rotation) <= 0:
            raise InputError("camera R must be a rotation matrix (orthonormal, determinant +1)")
        object.__setattr__(self, "R", rotation)
        object.__setattr__(self, "t", _read_only(self.t, (3,), "t"))

    @property
    def centre(self):
        """(3,) position of the projection centre in the world, metres."""
        return -self.R.T @ self.t

    def project(self, points_world):
        """Pixel coordinates (n, 2) of world points (n, 3), lens distortion included."""
        pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 1, 3)
        rvec, _ = cv2.Rodrigues(self.R)
        uv, _ = cv2.projectPoints(pts, rvec, self.t, self.K, self.distortion)
        return uv.reshape(-1, 2)

    def rays(self, pixels):
        """World directions (n, 3), unit length, of the rays through pixel coordinates (n, 2)."""
        uv = np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
        xy = cv2.undistortPoints(uv, self.K, self.distortion, criteria=_UNDISTORT_CRITERIA).reshape(-1, 2)
        # [x, y, 1] @ R spelled out: a BLAS call on (n, 3) x (3, 3) is slower than three broadcasts.
        d = xy[:, :1] * self.R[0] + xy[:, 1:] * self.R[1] + self.R[2]
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def plane_points(self, pixels):
        """Where the rays through pixels (n, 2) meet the plane z = 0: (n, 3), NaN where they miss it."""
        return self._meet_plane(self.rays(pixels))

    def lattice_plane_points(self, us, vs):
        """`plane_points` of the pixel lattice us (n,) x vs (m,) (increasing), as (m, n, 3).

        The undistortion (the costly part) is solved exactly at knots `KNOT_SPACING` apart and
        interpolated bilinearly between them; the distortion is smooth, so the interpolated normalized
        coordinates reproject within a ten-thousandth of a pixel (tested).
        """
        lattice = _Lattice(self, us, vs)
        return self.lattice_rows_plane_points(lattice, 0, lattice.shape[0])

    def lattice_rows_plane_points(self, lattice, start, stop):
        """Rows start:stop of `lattice_plane_points` of a `_Lattice` of this camera: (stop - start, n, 3)."""
        xy = lattice.normalized(start, stop)
        d = xy[..., :1] * self.R[0] + xy[..., 1:] * self.R[1] + self.R[2]
        return self._meet_plane(d.reshape(-1, 3)).reshape(stop - start, lattice.shape[1], 3)

    def _meet_plane(self, d):
        """Points (n, 3) where rays from the centre along d (n, 3) meet z = 0, NaN where they miss it."""
        c = self.centre
        with np.errstate(divide="ignore", invalid="ignore"):
            s = -c[2] / d[:, 2]
        s = np.where(s > 0, s, np.nan)
        return c + s[:, None] * d


class _Lattice:
    """A pixel lattice us (n,) x vs (m,) with its undistortion solved exactly at knots only.

    `knots` (kv, ku, 2) are the normalized coordinates at every `step`-th lattice point of each axis (the
    last included); `u0`, `fu` (n,) and `v0`, `fv` (m,) give each lattice point's knot interval and its
    fraction within it. Small (about 1/step^2 of the lattice), so it is kept per camera.
    """

    def __init__(self, camera, us, vs):
        us, vs = np.asarray(us, np.float64), np.asarray(vs, np.float64)
        self.shape = (len(vs), len(us))
        pitch = max(np.min(np.diff(us), initial=1.0), np.min(np.diff(vs), initial=1.0))
        step = max(1, int(KNOT_SPACING * camera.K[0, 0] / pitch))
        iu, iv = _lattice_knots(len(us), step), _lattice_knots(len(vs), step)
        uu, vv = np.meshgrid(us[iu], vs[iv])
        uv = np.stack([uu, vv], axis=-1).reshape(-1, 1, 2)
        self.knots = cv2.undistortPoints(uv, camera.K, camera.distortion, criteria=_UNDISTORT_CRITERIA).reshape(
            len(iv), len(iu), 2
        )
        (self.u0, self.fu), (self.v0, self.fv) = _knot_weights(iu, len(us)), _knot_weights(iv, len(vs))

    def normalized(self, start, stop):
        """Interpolated normalized coordinates (stop - start, n, 2) of lattice rows start:stop (along u first)."""
        v0, fv = self.v0[start:stop], self.fv[start:stop]
        used = slice(int(v0.min()), int(v0.max()) + 2)
        knots = self.knots[used]
        rows = knots[:, self.u0] * (1 - self.fu)[None, :, None] + knots[:, self.u0 + 1] * self.fu[None, :, None]
        v0 = v0 - used.start
        return rows[v0] * (1 - fv)[:, None, None] + rows[v0 + 1] * fv[:, None, None]


def _lattice_knots(n, step):
    """Indices 0, step, 2 step, ... of a lattice axis of n points, the last point included."""
    knots = np.arange(0, n, step)
    return knots if knots[-1] == n - 1 else np.append(knots, n - 1)


def _knot_weights(knots, n):
    """For each of n lattice points: the knot interval index (n,) and the fraction (n,) within it."""
    if len(knots) == 1:
        return np.zeros(n, int), np.zeros(n)
    i = np.arange(n)
    interval = np.clip(np.searchsorted(knots, i, side="right") - 1, 0, len(knots) - 2)
    return interval, (i - knots[interval]) / (knots[interval + 1] - knots[interval])


def look_at_camera(position_m, *, width, height, focal_px, distortion=DEFAULT_DISTORTION, target=(0.0, 0.0, 0.0)):
    """A camera at `position_m` (3,) whose optical axis passes through `target` (3,).

    Image "up" is the world +y direction as the camera sees it, which is well
    defined everywhere on the dome (a camera straight above sees the texel
    grid as stored: +x to the right, +y up). Only for an axis along y
    (a camera on the horizon at azimuth 90 or 270 degrees) world +z is used.
    The principal point is the image centre.
    """
    position = np.asarray(position_m, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - position
    norm = np.linalg.norm(forward)
    if not np.isfinite(norm) or norm < 1e-9:
        raise InputError(f"camera position {position.tolist()} must differ from its target")
    forward /= norm
    if not (np.isfinite(focal_px) and focal_px > 0):
        raise InputError(f"focal length must be positive pixels, got {focal_px}")
    up = _UP_HINT if abs(forward @ _UP_HINT) < _PARALLEL_COS else _UP_HINT_FALLBACK
    down = -(up - (up @ forward) * forward)
    down /= np.linalg.norm(down)
    right = np.cross(down, forward)
    R = np.stack([right, down, forward])
    K = np.array([[focal_px, 0.0, (width - 1) / 2.0], [0.0, focal_px, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
    return CameraModel(width, height, K, np.asarray(distortion, dtype=np.float64), R, -R @ position)


def dome_cameras(geometry, view_dirs, *, width, height, focal_px=None, holder=None, distortion=DEFAULT_DISTORTION):
    """One camera per view direction (n, 3), at `geometry.radius_m` along it, looking at the sample centre.

    All cameras share one lens. Its default focal length makes the holder's
    board (default `SampleHolder()`) span `FRAME_FILL` of the image in the
    view where it needs the most room, so it is whole in every view.
    """
    dirs = np.asarray(view_dirs, dtype=np.float64).reshape(-1, 3)
    dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    if np.any(dirs[:, 2] <= 0):
        raise InputError("view directions must point above the sample plane (z > 0)")
    positions = geometry.radius_m * dirs
    if focal_px is None:
        holder = holder or SampleHolder()
        corners = holder.board_corners_world()
        # Extent of the board at focal length 1 px, relative to half the image size, without distortion.
        need = 0.0
        for p in positions:
            cam = look_at_camera(p, width=width, height=height, focal_px=1.0, distortion=np.zeros(5))
            x = corners @ cam.R.T + cam.t
            need = max(
                need,
                np.max(np.abs(x[:, 0] / x[:, 2])) / (width / 2.0),
                np.max(np.abs(x[:, 1] / x[:, 2])) / (height / 2.0),
            )
        focal_px = FRAME_FILL / need
    return [look_at_camera(p, width=width, height=height, focal_px=focal_px, distortion=distortion) for p in positions]


@dataclass(frozen=True)
class SensorModel:
    """A linear Bayer sensor.

    Attributes
    ----------
    full_well_e, read_noise_e : float
        Electrons at saturation; standard deviation of the read noise, electrons.
    bits : int
        ADC resolution; values are stored in 16-bit words.
    black_level, white_level : int
        Digital numbers of no light and of the full well (the gain maps one to the other).
    vignetting : float
        Relative fall-off at the image corner, 0 = none (cos^4-like profile).
    cfa : str
        Bayer layout, a key of `acquisition.dng.CFA_PATTERNS`.
    sensitivity : float
        Electrons per unit radiance per second at the image centre: radiance
        0.5 fills half the well in 1/30 s.
    """

    full_well_e: float = 20000.0
    read_noise_e: float = 3.0
    bits: int = 14
    black_level: int = 512
    white_level: int = 16383
    vignetting: float = 0.3
    cfa: str = "RGGB"
    sensitivity: float = 6.0e5

    def __post_init__(self):
        if not (self.full_well_e > 0 and self.read_noise_e >= 0 and self.sensitivity > 0):
            raise InputError("sensor full well and sensitivity must be positive, read noise >= 0")
        if not (8 <= self.bits <= 16 and 0 <= self.black_level < self.white_level <= 2**self.bits - 1):
            raise InputError(
                f"sensor needs 8..16 bits and 0 <= black < white <= 2^bits - 1, got "
                f"{self.bits} bits, black {self.black_level}, white {self.white_level}"
            )
        if not (0 <= self.vignetting < 1):
            raise InputError(f"vignetting is a fall-off in [0, 1), got {self.vignetting}")
        if self.cfa not in CFA_PATTERNS:
            raise InputError(f"unknown CFA pattern '{self.cfa}'; choose one of {', '.join(CFA_PATTERNS)}")

    @property
    def gain_dn_per_e(self):
        """Digital numbers per electron."""
        return (self.white_level - self.black_level) / self.full_well_e

    def vignetting_map(self, height, width):
        """Relative illumination (H, W): 1 at the centre, 1 - vignetting at the corners."""
        return _vignetting_map(height, width, self.vignetting).copy()

    def normalized_signal(self, radiance_image, exposure_s):
        """Noise-free decoded value (H, W, 3) of a radiance image, before clipping (1 = white level)."""
        v = self.vignetting_map(*np.shape(radiance_image)[:2])
        return np.asarray(radiance_image) * (self.sensitivity * exposure_s / self.full_well_e) * v[..., None]


@lru_cache(maxsize=16)
def _vignetting_map(height, width, vignetting):
    """cos^4 of an angle whose tangent grows linearly with the distance from the centre."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
    r2 = ((xx - (width - 1) / 2.0) ** 2 + (yy - (height - 1) / 2.0) ** 2) / (
        ((width - 1) / 2.0) ** 2 + ((height - 1) / 2.0) ** 2
    )
    tan2_corner = (1.0 - vignetting) ** -0.5 - 1.0  # cos^4 = 1 - vignetting at the corner
    out = (1.0 / (1.0 + tan2_corner * r2) ** 2).astype(np.float32)
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class SampleHolder:
    """The sample on a ChArUco board (plane z = 0), sizes in millimetres.

    The board's `squares` (columns, rows) of `square_mm` are centred on the
    sample; the sample (`sample_size_mm` = width along x, height along y)
    covers the middle squares and must leave at least one ring of squares
    free. Albedos are Lambertian reflectances in [0, 1].
    """

    sample_size_mm: tuple = (40.0, 40.0)
    squares: tuple = (8, 8)
    square_mm: float = 10.0
    marker_mm: float = 7.5
    dictionary: str = "DICT_4X4_1000"
    board_black: float = 0.04
    board_white: float = 0.85
    background_albedo: float = 0.2

    def __post_init__(self):
        object.__setattr__(self, "sample_size_mm", tuple(float(v) for v in self.sample_size_mm))
        object.__setattr__(self, "squares", tuple(int(v) for v in self.squares))
        if len(self.sample_size_mm) != 2 or min(self.sample_size_mm) <= 0:
            raise InputError(f"sample size must be two positive millimetres, got {self.sample_size_mm}")
        if len(self.squares) != 2 or min(self.squares) < 3:
            raise InputError(f"board needs at least 3x3 squares, got {self.squares}")
        if not (0 < self.marker_mm < self.square_mm):
            raise InputError(f"marker ({self.marker_mm} mm) must be smaller than its square ({self.square_mm} mm)")
        free = [(n - 2) * self.square_mm for n in self.squares]
        if self.sample_size_mm[0] > free[0] or self.sample_size_mm[1] > free[1]:
            raise InputError(
                f"sample {self.sample_size_mm} mm does not leave a ring of squares free on a "
                f"{self.squares} board of {self.square_mm} mm squares"
            )
        if not hasattr(cv2.aruco, self.dictionary) or not self.dictionary.startswith("DICT_"):
            raise InputError(f"unknown ArUco dictionary '{self.dictionary}' (e.g. DICT_4X4_1000)")
        if not all(0 <= a <= 1 for a in (self.board_black, self.board_white, self.background_albedo)):
            raise InputError("albedos must lie in [0, 1]")

    @property
    def board_size_mm(self):
        """(width, height) of the board in millimetres."""
        return self.squares[0] * self.square_mm, self.squares[1] * self.square_mm

    def cv2_board(self):
        """The `cv2.aruco.CharucoBoard` (sizes in metres) that calibration detects."""
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(self.squares, self.square_mm / 1000.0, self.marker_mm / 1000.0, dictionary)

    def board_to_world(self):
        """(R (3, 3), t (3,)) with x_world = R @ x_board + t, both in metres.

        OpenCV's board frame has its origin at the top-left corner of the
        board image, x along its columns, y along its rows (down) and z into
        the board; the board image's top edge is the +y edge of the sample.
        """
        w, h = (v / 1000.0 for v in self.board_size_mm)
        return np.diag([1.0, -1.0, -1.0]), np.array([-w / 2.0, h / 2.0, 0.0])

    def board_corners_world(self):
        """(4, 3) world corners of the board, metres."""
        w, h = (v / 2000.0 for v in self.board_size_mm)
        return np.array([[-w, -h, 0.0], [w, -h, 0.0], [w, h, 0.0], [-w, h, 0.0]])

    def board_image(self, px_per_mm):
        """Albedo float32 (rows, cols) of the board at `px_per_mm`, row 0 at the +y edge."""
        return _board_albedo(self, float(px_per_mm)).copy()


@lru_cache(maxsize=4)
def _board_albedo(holder, px_per_mm):
    w, h = holder.board_size_mm
    size = (int(round(w * px_per_mm)), int(round(h * px_per_mm)))
    img = holder.cv2_board().generateImage(size, marginSize=0, borderBits=1)
    out = holder.board_black + (holder.board_white - holder.board_black) * (img.astype(np.float32) / 255.0)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=4)
def _supersampled_lattice(K_bytes, distortion_bytes, rows, cols, supersample):
    """The `_Lattice` of the supersampled pixel centres of a lens (K, distortion as bytes of float64) and size.

    It does not depend on the camera's pose, so every dome camera (one lens) and every photo of the outside
    camera shares one: the undistortion is solved once per lens, and kept once.
    """
    lens = CameraModel(
        cols // supersample,
        rows // supersample,
        np.frombuffer(K_bytes).reshape(3, 3),
        np.frombuffer(distortion_bytes),
        np.eye(3),
        np.zeros(3),
    )
    # Centres of the supersampled pixels in camera pixel coordinates (pixel centres at integers).
    us = (np.arange(cols) + 0.5) / supersample - 0.5
    vs = (np.arange(rows) + 0.5) / supersample - 0.5
    return _Lattice(lens, us, vs)


class _SceneGeometry:
    """What one camera sees on the plane, kept small: the undistortion at the lattice knots, the board texture.

    Rendering recomputes each supersampled pixel's ray from the knots, so memory is the output image (plus,
    for the numpy reference, one band of `_BAND_ROWS` rows) whatever the camera's size.
    """

    def __init__(self, camera, holder, supersample):
        if int(supersample) < 1:
            raise InputError(f"supersample must be a positive integer, got {supersample}")
        ss = self.supersample = int(supersample)
        self.camera, self.holder = camera, holder
        self.shape = (camera.height * ss, camera.width * ss)
        self.lattice = _supersampled_lattice(camera.K.tobytes(), camera.distortion.tobytes(), *self.shape, ss)
        footprint_mm = 1000.0 * np.linalg.norm(camera.centre) / (camera.K[0, 0] * ss)
        ppmm = 2.0 ** np.ceil(np.log2(max(_BOARD_TEXELS_PER_PIXEL / footprint_mm, _MIN_MARKER_PX / holder.marker_mm)))
        self.board_ppmm = float(min(_MAX_BOARD_PX_PER_MM, ppmm))
        self.board = _board_albedo(holder, self.board_ppmm)

    def _band(self, start, stop):
        """Per supersampled pixel of rows start:stop: plane points (m), in-sample mask, texel mm, albedo."""
        holder = self.holder
        points = self.camera.lattice_rows_plane_points(self.lattice, start, stop)
        hit = np.isfinite(points[..., 0])
        x_mm = np.where(hit, points[..., 0] * 1000.0, np.inf)
        y_mm = np.where(hit, points[..., 1] * 1000.0, np.inf)
        sw, sh = holder.sample_size_mm
        bw, bh = holder.board_size_mm
        in_sample = (np.abs(x_mm) <= sw / 2.0) & (np.abs(y_mm) <= sh / 2.0)
        in_board = (np.abs(x_mm) <= bw / 2.0) & (np.abs(y_mm) <= bh / 2.0)
        # Millimetres from the sample's top-left (-x, +y) corner, for the texture lookup.
        sample_x_mm = np.where(in_sample, x_mm + sw / 2.0, 0.0).astype(np.float32)
        sample_y_mm = np.where(in_sample, sh / 2.0 - y_mm, 0.0).astype(np.float32)
        ppmm = self.board_ppmm
        bx = np.where(in_board, (x_mm + bw / 2.0) * ppmm - 0.5, 0).astype(np.float32)
        by = np.where(in_board, (bh / 2.0 - y_mm) * ppmm - 0.5, 0).astype(np.float32)
        board_albedo = cv2.remap(self.board, bx, by, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        albedo = np.where(
            in_board, board_albedo, np.where(hit, np.float32(holder.background_albedo), np.float32(0.0))
        ).astype(np.float32)
        albedo[in_sample] = 0.0
        return np.where(hit[..., None], points, 0.0), in_sample, sample_x_mm, sample_y_mm, albedo

    @staticmethod
    def _light(light_dir, light_pos_m):
        """(cosine of a distant light or None, position (3,) of a point light or None), checked."""
        if (light_dir is None) == (light_pos_m is None):
            raise InputError("give exactly one of light_dir (distant light) and light_pos_m (point light)")
        if light_dir is not None:
            l = np.asarray(light_dir, dtype=np.float64)
            n = np.linalg.norm(l)
            if l.shape != (3,) or not np.isfinite(n) or n == 0:
                raise InputError(f"light direction must be a non-zero 3-vector, got {light_dir}")
            return max(float(l[2] / n), 0.0), None
        p = np.asarray(light_pos_m, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)) or p[2] <= 0:
            raise InputError(f"light position must be a 3-vector above the plane (z > 0), got {light_pos_m}")
        return None, p

    @staticmethod
    def _irradiance_factor(points_m, cosine, position):
        """LIGHT_IRRADIANCE-relative irradiance on the plane: scalar (distant) or (rows, cols) (point light)."""
        if position is None:
            return cosine
        to_light = position - points_m
        r2 = np.einsum("...k,...k->...", to_light, to_light)
        cos = to_light[..., 2] / np.sqrt(r2)
        # Normalized to the irradiance the light gives the sample centre from its distance (inverse square law).
        return (np.maximum(cos, 0.0) * (position @ position) / r2).astype(np.float32)

    @staticmethod
    def _texture(texture):
        texture = np.ascontiguousarray(texture, dtype=np.float32)
        if texture.ndim != 3 or texture.shape[2] != 3 or min(texture.shape[:2]) < 1:
            raise InputError(f"sample texture must be (h, w, 3), got {texture.shape}")
        if not np.all(np.isfinite(texture)) or np.any(texture < 0):
            raise DataError("sample texture has NaN, infinite or negative radiance")
        return texture

    def render(self, texture, light_dir=None, light_pos_m=None):
        """Radiance float32 (H, W, 3), in one compiled pass (`simulators._scene_numba`) split in row blocks over
        the worker threads (`simulators._threads`)."""
        texture = self._texture(texture)
        cosine, position = self._light(light_dir, light_pos_m)
        lambert = (1.0 if position is not None else cosine) * LIGHT_IRRADIANCE / np.pi
        light = np.zeros(4) if position is None else np.append(position, 1.0)
        out = np.empty((self.camera.height, self.camera.width, 3), np.float32)
        lat = self.lattice
        scene = (
            lat.knots,
            lat.u0,
            lat.fu,
            lat.v0,
            lat.fv,
            self.camera.R,
            self.camera.centre,
            self.supersample,
            np.array(self.holder.sample_size_mm, np.float64),
            np.array(self.holder.board_size_mm, np.float64),
            texture,
            self.board,
            self.board_ppmm,
            float(self.holder.background_albedo),
            float(lambert),
            light,
        )
        # row blocks on the worker threads: every pixel is computed alone, so the image is the same to the bit
        for_row_blocks(lambda start, stop: render_scene_numba(*scene, start, out[start:stop]), out.shape[0])
        return out

    def render_reference(self, texture, light_dir=None, light_pos_m=None):
        """`render` with numpy and OpenCV arrays, `_BAND_ROWS` image rows at a time: the tested reference."""
        texture = self._texture(texture)
        cosine, position = self._light(light_dir, light_pos_m)
        ss = self.supersample
        h, w = texture.shape[:2]
        sw, sh = self.holder.sample_size_mm
        out = np.empty((self.camera.height, self.camera.width, 3), np.float32)
        for top in range(0, self.camera.height, _BAND_ROWS):
            bottom = min(top + _BAND_ROWS, self.camera.height)
            points, in_sample, sample_x_mm, sample_y_mm, albedo = self._band(top * ss, bottom * ss)
            shade = self._irradiance_factor(points, cosine, position)
            map_col = (sample_x_mm * np.float32(w / sw) - 0.5).astype(np.float32)
            map_row = (sample_y_mm * np.float32(h / sh) - 0.5).astype(np.float32)
            # Texels are areas of constant radiance (a measured texel is the mean over its area), so a camera
            # pixel inside one texel sees exactly that texel's value: nearest-texel lookup, then the
            # supersampling box filter integrates pixels that straddle texel edges.
            sample = cv2.remap(texture, map_col, map_row, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
            lambert = albedo * np.float32(shade * LIGHT_IRRADIANCE / np.pi)
            image = np.where(in_sample[..., None], sample, lambert[..., None]).astype(np.float32)
            if ss > 1:
                image = cv2.resize(image, (self.camera.width, bottom - top), interpolation=cv2.INTER_AREA)
            out[top:bottom] = image
        return out


#: Image rows per band of the numpy reference renderer (its memory: one band of supersampled pixels).
_BAND_ROWS = 32
#: Valid `method` choices of `render_scene`: the compiled renderer and its numpy reference.
RENDER_METHODS = ("numba", "numpy")


def render_scene(camera, holder, sample_texture, light_dir=None, *, light_pos_m=None, supersample=2, method="numba"):
    """Linear radiance image float32 (H, W, 3) of the holder as `camera` sees it.

    Parameters
    ----------
    camera : CameraModel
    holder : SampleHolder
    sample_texture : float32 (h, w, 3)
        Radiance of the sample's texels for this view and light (e.g. one
        image of a measurement); texel (row, col) covers the sample area with
        row 0 at the +y edge.
    light_dir : (3,), optional
        Direction towards a distant light (irradiance LIGHT_IRRADIANCE facing it).
    light_pos_m : (3,), optional
        Position of a point light instead, metres; its irradiance at the sample
        centre equals that of a distant light from the same direction.
    supersample : int
        Rays per pixel along each axis, averaged (box filter).
    method : {"numba", "numpy"}
        The compiled renderer or its numpy reference (band by band); they agree within
        `docs/imaging.md`'s stated tolerance (tested).

    The sample texture is used as given (it already holds the light); the
    board and background are Lambertian and shaded here.
    """
    if method not in RENDER_METHODS:
        raise InputError(f"unknown render method '{method}'; choose one of {', '.join(RENDER_METHODS)}")
    geometry = _SceneGeometry(camera, holder, supersample)
    render = geometry.render if method == "numba" else geometry.render_reference
    return render(sample_texture, light_dir, light_pos_m)


def site_signal(radiance_image, sensor):
    """Electrons per second (H, W) float32 at each Bayer site of a radiance image (H, W, 3): the radiance of
    the site's colour times the sensor's sensitivity and vignetting (what `expose` integrates)."""
    image = np.asarray(radiance_image, dtype=np.float32)
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] % 2 or image.shape[1] % 2:
        raise InputError(f"radiance image must be (H, W, 3) with even H and W, got {image.shape}")
    if not np.all(np.isfinite(image)) or np.any(image < 0):
        raise DataError("radiance image has NaN, infinite or negative values")
    h, w = image.shape[:2]
    site = np.empty((h, w), np.float32)
    for i, colour in enumerate(CFA_PATTERNS[sensor.cfa]):  # the 2x2 sites in row order, each a strided view
        site[i // 2 :: 2, i % 2 :: 2] = image[i // 2 :: 2, i % 2 :: 2, colour]
    site *= np.float32(sensor.sensitivity)
    site *= _vignetting_map(h, w, sensor.vignetting)
    return site


#: Valid `method` choices of `expose_signal` and `expose`: the compiled exposure and its numpy reference.
EXPOSE_METHODS = ("numba", "numpy")


def expose_signal(signal, exposure_s, sensor, rng, *, method="numba"):
    """Expose sites of `signal` electrons per second (H, W) for `exposure_s` seconds: a uint16 (H, W) mosaic.

    Poisson distributed electrons plus Gaussian read noise; then the gain to digital numbers (the full well
    maps to the white level), the black level offset, rounding and clipping to [0, white level]. As in most
    cameras at base ISO the converter clips, so saturated sites read exactly the white level. `method`
    "numba" (`simulators._noise_numba`) draws in `_NOISE_STREAMS` row blocks on the worker threads, each from
    a generator seeded from `rng`, so its draws are not the "numpy" reference's but come from the same exact
    distributions (tested); a seed gives other (but always the same) noise.
    """
    if method not in EXPOSE_METHODS:
        raise InputError(f"unknown exposure method '{method}'; choose one of {', '.join(EXPOSE_METHODS)}")
    if not (np.isfinite(exposure_s) and exposure_s > 0):
        raise InputError(f"exposure time must be positive seconds, got {exposure_s}")
    if method == "numba":
        signal = np.asarray(signal)
        if signal.ndim != 2:
            raise InputError(f"site signal must be (H, W), got shape {signal.shape}")
        # float32 (what `site_signal` gives) as it is, anything else as float64 as the reference takes it
        signal = np.ascontiguousarray(signal, np.float32 if signal.dtype == np.float32 else np.float64)
        out = np.empty(signal.shape, np.uint16)
        invalid = _expose_numba_streams(signal, exposure_s, sensor, rng, out)
        if invalid:
            raise DataError(f"site signal has {invalid} negative, NaN or infinite values")
        return out
    mean_e = np.asarray(signal, np.float64) * exposure_s
    if not np.all(mean_e >= 0) or not np.all(np.isfinite(mean_e)):
        raise DataError("site signal has negative, NaN or infinite values")
    electrons = rng.poisson(mean_e) + rng.normal(0.0, sensor.read_noise_e, size=mean_e.shape)
    dn = np.rint(sensor.black_level + electrons * sensor.gain_dn_per_e)
    return np.clip(dn, 0, sensor.white_level).astype(np.uint16)


#: Row blocks of a mosaic that `expose_signal` "numba" draws from a generator each, on the worker threads: a
#: fixed number, so a seed gives the same mosaic however many threads there are.
_NOISE_STREAMS = 8


def _expose_numba_streams(signal, exposure_s, sensor, rng, out):
    """`expose_numba` of `signal` (H, W) into `out` uint16 (H, W) in `_NOISE_STREAMS` row blocks at once, each
    with its own PCG64 stream (`SeedSequence.spawn` of entropy drawn from `rng`); returns its invalid sites."""
    blocks = row_blocks(signal.shape[0], _NOISE_STREAMS)
    seeds = np.random.SeedSequence(rng.integers(0, 2**63, size=4)).spawn(len(blocks))
    streams = [np.random.Generator(np.random.PCG64(seed)) for seed in seeds]
    levels = (sensor.read_noise_e, sensor.gain_dn_per_e, sensor.black_level, sensor.white_level)

    def expose_blocks(first, last):
        invalid = 0
        for (start, stop), stream in zip(blocks[first:last], streams[first:last]):
            invalid += expose_numba(signal[start:stop], exposure_s, *levels, stream, out[start:stop])
        return invalid

    return sum(for_row_blocks(expose_blocks, len(blocks)))


def expose(radiance_image, exposure_s, sensor, rng, *, method="numba"):
    """Expose a radiance image (H, W, 3) for `exposure_s` seconds: a uint16 (H, W) Bayer mosaic
    (`site_signal`, then `expose_signal` by `method`)."""
    return expose_signal(site_signal(radiance_image, sensor), exposure_s, sensor, rng, method=method)


class SimulatedCamera:
    """One dome camera: renders, exposes and writes a DNG each time the firmware fires it."""

    def __init__(self, name, camera, sensor, holder, *, supersample=2):
        self.name = str(name)
        self.camera = camera
        self.sensor = sensor
        self.holder = holder
        self.supersample = int(supersample)
        self._geometry = None

    def render(self, sample_texture, light_dir=None, *, light_pos_m=None):
        """Radiance image (H, W, 3) as `render_scene` gives it; the undistortion knots are computed once."""
        if self._geometry is None:
            self._geometry = _SceneGeometry(self.camera, self.holder, self.supersample)
        return self._geometry.render(sample_texture, light_dir, light_pos_m)

    def signal(self, sample_texture, light_dir=None, *, light_pos_m=None):
        """Electrons per second (H, W) float32 at the sensor's sites for this scene (`site_signal` of `render`)."""
        return site_signal(self.render(sample_texture, light_dir, light_pos_m=light_pos_m), self.sensor)

    def capture(self, sample_texture, light_dir, exposure_s, out_path, rng, *, light_pos_m=None, overwrite=False):
        """Render, expose and write a DNG to `out_path` (atomically: a hidden temporary name, then rename)."""
        signal = self.signal(sample_texture, light_dir, light_pos_m=light_pos_m)
        self.write_exposure(signal, exposure_s, out_path, rng, overwrite=overwrite)

    def write_exposure(self, signal, exposure_s, out_path, rng, *, overwrite=False):
        """Expose a `signal` (H, W) of this camera (as `signal` gives it) and write the DNG, atomically."""
        write_dng(
            out_path,
            expose_signal(signal, exposure_s, self.sensor, rng),
            cfa=self.sensor.cfa,
            black_level=self.sensor.black_level,
            white_level=self.sensor.white_level,
            exposure_s=exposure_s,
            camera=f"btfdome simulated camera {self.name}",
            overwrite=overwrite,
        )
