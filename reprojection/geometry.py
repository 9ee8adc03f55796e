"""Cameras, the sample's texel grid and the sample holder's frame, in the sample frame (metres).

The sample frame (`docs/formats.md`): origin at the centre of the texel grid,
z the surface normal, x along texel columns, y towards decreasing row index.
The sample holder is a board (ChArUco) centred on the sample: OpenCV's board
frame has its origin at the board's top-left corner, x along the board image's
columns, y along its rows (down) and z into the board, and the board image's
top edge is the sample's +y edge. So x_world = diag(1, -1, -1) x_board +
(-w/2, h/2, 0) for a board of w x h metres.
"""

from dataclasses import dataclass, field

import cv2
import numpy as np

from btfcore.errors import InputError

__all__ = ["PinholeCamera", "TexelGrid", "board_to_world", "camera_from_board_pose"]


def _array(value, shape, what):
    a = np.array(value, dtype=np.float64)
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise InputError(f"camera {what} must be finite numbers of shape {shape}, got {a.shape}")
    return a


@dataclass(frozen=True, eq=False)
class PinholeCamera:
    """A calibrated camera: `size` (width, height) px, `K` (3, 3), OpenCV `distortion` (k1, k2, p1, p2[, k3...]),
    pose `R` (3, 3), `t` (3,) with x_camera = R x_world + t (camera x right, y down, z forward)."""

    size: tuple
    K: np.ndarray = field(repr=False)
    distortion: np.ndarray = field(repr=False)
    R: np.ndarray = field(repr=False)
    t: np.ndarray = field(repr=False)

    def __post_init__(self):
        object.__setattr__(self, "size", tuple(int(v) for v in self.size))
        object.__setattr__(self, "K", _array(self.K, (3, 3), "K"))
        dist = np.array(self.distortion, dtype=np.float64).ravel()
        if dist.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(dist)):
            raise InputError(f"camera distortion must be 4, 5, 8, 12 or 14 OpenCV coefficients, got {dist.size}")
        object.__setattr__(self, "distortion", dist)
        R = _array(self.R, (3, 3), "R")
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0:
            raise InputError("camera R must be a rotation matrix")
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", _array(self.t, (3,), "t"))

    @property
    def centre(self):
        """(3,) projection centre in the sample frame, metres."""
        return -self.R.T @ self.t

    def project(self, points):
        """Pixel coordinates (..., 2) of points (..., 3) in the sample frame (pixel centres at integers).

        OpenCV's camera model (radial k1..k6, tangential p1, p2, thin prism s1..s4) in numpy: the same
        pixels as `cv2.projectPoints` (`project_reference`) to 1e-9 px, 5 to 10 times faster for the
        million points of a rectification (projectPoints always computes its Jacobian). A tilted sensor
        (14 coefficients) goes through OpenCV."""
        if self.distortion.size == 14:
            return self.project_reference(points)
        pts = np.asarray(points, dtype=np.float64)
        c = pts @ self.R.T + self.t
        inverse_z = np.divide(1.0, c[..., 2], out=np.ones_like(c[..., 2]), where=c[..., 2] != 0)  # as OpenCV
        x, y = c[..., 0] * inverse_z, c[..., 1] * inverse_z
        k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = np.pad(self.distortion, (0, 12 - self.distortion.size))
        r2 = x * x + y * y
        r4 = r2 * r2
        r6 = r4 * r2
        radial = (1 + k1 * r2 + k2 * r4 + k3 * r6) / (1 + k4 * r2 + k5 * r4 + k6 * r6)
        xy2 = 2 * x * y
        xd = x * radial + p1 * xy2 + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r4
        yd = y * radial + p1 * (r2 + 2 * y * y) + p2 * xy2 + s3 * r2 + s4 * r4
        (fx, _, cx), (_, fy, cy) = self.K[:2]  # projectPoints ignores the skew K[0, 1] too
        return np.stack([fx * xd + cx, fy * yd + cy], axis=-1)

    def project_reference(self, points):
        """`project` through `cv2.projectPoints`: the reference of tests, and the projection of tilted sensors."""
        pts = np.asarray(points, dtype=np.float64)
        rvec, _ = cv2.Rodrigues(self.R)
        uv, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), rvec, self.t, self.K, self.distortion)
        return uv.reshape(pts.shape[:-1] + (2,))

    def depth(self, points):
        """Distance along the optical axis (...,) of points (..., 3); positive in front of the camera."""
        return np.asarray(points) @ self.R[2] + self.t[2]


@dataclass(frozen=True)
class TexelGrid:
    """`rows` x `cols` texels of `pitch_mm`, centred on the sample frame's origin."""

    rows: int
    cols: int
    pitch_mm: float

    def __post_init__(self):
        if self.rows < 1 or self.cols < 1 or not (np.isfinite(self.pitch_mm) and self.pitch_mm > 0):
            raise InputError(
                f"texel grid needs positive size and pitch, got {self.rows}x{self.cols} at {self.pitch_mm} mm"
            )

    @property
    def shape(self):
        return (self.rows, self.cols)

    def points(self, supersample=1, inset=0.0):
        """Sample-frame positions (rows*s, cols*s, 3) in metres of s x s sub-texel centres per texel; with
        `inset` > 0 (share of a texel edge) they are spread over the texel less that margin on each side."""
        if not 0.0 <= inset < 0.5:
            raise ValueError(f"inset must be in [0, 0.5), got {inset}")
        s = int(supersample)
        pitch = self.pitch_mm / 1000.0
        local = 0.5 + ((np.arange(s) + 0.5) / s - 0.5) * (1.0 - 2.0 * inset)
        cols = (np.arange(self.cols)[:, None] + local).ravel()
        rows = (np.arange(self.rows)[:, None] + local).ravel()
        x = (cols - self.cols / 2.0) * pitch
        y = (self.rows / 2.0 - rows) * pitch
        xx, yy = np.meshgrid(x, y)
        return np.stack([xx, yy, np.zeros_like(xx)], axis=-1)


def board_to_world(board_size_mm):
    """(R, t) with x_world = R x_board + t (metres) for a board of (width, height) mm centred on the sample."""
    w, h = (v / 1000.0 for v in board_size_mm)
    return np.diag([1.0, -1.0, -1.0]), np.array([-w / 2.0, h / 2.0, 0.0])


def camera_from_board_pose(size, K, distortion, R_board, t_board, board_size_mm):
    """The camera in the sample frame from a board pose (x_camera = R_board x_board + t_board)."""
    R_bw, t_bw = board_to_world(board_size_mm)
    # x_board = R_bw^T (x_world - t_bw)  =>  x_camera = R_board R_bw^T x_world + (t_board - R_board R_bw^T t_bw)
    R = np.asarray(R_board, dtype=np.float64) @ R_bw.T
    t = np.asarray(t_board, dtype=np.float64).ravel() - R @ t_bw
    return PinholeCamera(size, K, distortion, R, t)
