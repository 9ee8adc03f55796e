"""Camera geometry: board detection, intrinsic calibration with outlier rejection, board pose.

Boards are ChArUco (OpenCV `aruco.CharucoDetector`) or plain chessboards
(`findChessboardCornersSB`, falling back to `findChessboardCorners` +
`cornerSubPix`). Object points are in the board's unit (millimetres), so
translations come out in millimetres. Image points are in pixels with (0, 0)
the centre of the top-left pixel (OpenCV's convention).

The method and the measured figures are in docs/calibration.md.
"""

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from btfcore.errors import DataError, InputError

__all__ = [
    "BoardSpec",
    "Detection",
    "Intrinsics",
    "CameraCalibration",
    "board_spec",
    "detect_board",
    "calibrate_camera",
    "board_pose",
    "reprojection_residuals",
    "quality_warnings",
]

#: A view is an outlier when its RMS exceeds median + this many robust sigmas (1.4826 MAD).
VIEW_OUTLIER_SIGMAS = 3.0
#: ... and exceeds the median by at least this much, so tiny spreads never reject good views (px).
VIEW_OUTLIER_FLOOR_PX = 0.15
#: A point is an outlier when its residual exceeds this many robust sigmas of all residuals ...
POINT_OUTLIER_SIGMAS = 5.0
#: ... and this many pixels.
POINT_OUTLIER_FLOOR_PX = 1.0
#: Calibration needs at least this many views after rejection, and this many points per view.
MIN_VIEWS, MIN_POINTS = 3, 6
#: Rounds of calibrate -> reject -> calibrate.
REJECTION_ROUNDS = 3
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
_CALIB_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-10)
#: A calibration is badly determined when the half-set cross-check's mean exceeds this share of the image
#: diagonal, the focal lengths' standard deviation this share of them, or the principal point's this share
#: of the image's smaller side. Set between the four real calibrations of docs/calibration.md (at most 1.35%,
#: 0.19% and 0.24%) and issue 15's 13-shot dome calibration at 320x240 (98 px = 25% of the diagonal, cy +- 8.7 px
#: = 3.6%).
MAX_CROSS_CHECK_SHARE, MAX_FOCAL_STD_SHARE, MAX_CENTRE_STD_SHARE = 0.02, 0.02, 0.02
#: Step of the pixel grid on which the two half calibrations are compared (px).
_CROSS_GRID_STEP = 16


@dataclass(frozen=True)
class BoardSpec:
    """A calibration board.

    kind : "charuco" or "chessboard"; squares : (columns, rows) of squares;
    square_mm, marker_mm : sizes in mm (marker only for ChArUco); dictionary : ArUco name.
    """

    kind: str
    squares: tuple
    square_mm: float
    marker_mm: float | None = None
    dictionary: str = "DICT_4X4_1000"

    @property
    def inner_corners(self):
        """(columns, rows) of inner corners: one fewer than squares each way."""
        return self.squares[0] - 1, self.squares[1] - 1

    def as_dict(self):
        return {
            "kind": self.kind,
            "squares": list(self.squares),
            "square_mm": self.square_mm,
            "marker_mm": self.marker_mm,
            "dictionary": self.dictionary if self.kind == "charuco" else None,
        }

    def _charuco(self):
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(self.squares, self.square_mm, self.marker_mm, d)

    def chessboard_points(self):
        """(n, 3) float32 object points of the inner corners, row by row, z = 0."""
        cols, rows = self.inner_corners
        grid = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2).astype(np.float32) * np.float32(self.square_mm)
        return np.hstack([grid, np.zeros((len(grid), 1), np.float32)])


def board_spec(kind, squares, square_mm, marker_mm=None, dictionary="DICT_4X4_1000"):
    """A validated `BoardSpec`; `InputError` with the valid choices for bad values."""
    if kind not in ("charuco", "chessboard"):
        raise InputError(f"unknown board '{kind}'; use charuco or chessboard")
    squares = tuple(int(v) for v in squares)
    if len(squares) != 2 or min(squares) < 3:
        raise InputError(f"board of {squares} squares: need at least 3x3 squares")
    if not 0 < square_mm < np.inf:
        raise InputError(f"square size {square_mm} mm must be a positive number")
    if kind == "charuco":
        if marker_mm is None:
            marker_mm = 0.75 * square_mm
        if not 0 < marker_mm < square_mm:
            raise InputError(
                f"marker size {marker_mm} mm must be positive and smaller than the square ({square_mm} mm)"
            )
        if not dictionary.startswith("DICT_") or not hasattr(cv2.aruco, dictionary):
            names = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))
            raise InputError(f"unknown ArUco dictionary '{dictionary}'; one of {', '.join(names)}")
        markers = squares[0] * squares[1] // 2  # a ChArUco board has a marker in every other square
        available = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary)).bytesList.shape[0]
        if markers > available:
            raise InputError(
                f"a {squares[0]}x{squares[1]} ChArUco board needs {markers} markers but {dictionary} has "
                f"{available}; check --squares or --dictionary"
            )
        return BoardSpec("charuco", squares, float(square_mm), float(marker_mm), dictionary)
    return BoardSpec("chessboard", squares, float(square_mm), None, dictionary)


@dataclass(frozen=True)
class Detection:
    """Board corners found in one image.

    image_points : (n, 2) float32 pixels; object_points : (n, 3) float32 mm;
    ids : (n,) int corner ids (row-major over the inner corners); image_size : (width, height).
    """

    image_points: np.ndarray = field(repr=False)
    object_points: np.ndarray = field(repr=False)
    ids: np.ndarray = field(repr=False)
    image_size: tuple

    def __len__(self):
        return len(self.ids)

    def subset(self, keep):
        """The detection with only the points where `keep` (n,) is true."""
        return Detection(self.image_points[keep], self.object_points[keep], self.ids[keep], self.image_size)


def _gray(image):
    image = np.asarray(image)
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if image.dtype != np.uint8:
        # detectors want 8 bit; scale by the image's own range so linear float or 16-bit data work too
        lo, hi = np.percentile(image, (0.5, 99.5))
        image = np.clip((image - lo) * (255.0 / max(hi - lo, 1e-12)), 0, 255).astype(np.uint8)
    return image


def detect_board(image, spec):
    """Find the board's corners in an image (H, W) or (H, W, 3) BGR, any dtype.

    ChArUco corners are refined by OpenCV from the markers found (so a board
    whose middle is hidden still gives the corners around it); chessboard
    corners by the sector-based detector. Raises `DataError` when fewer than
    `MIN_POINTS` corners are found.
    """
    gray = _gray(image)
    size = (gray.shape[1], gray.shape[0])
    if spec.kind == "charuco":
        board = spec._charuco()
        corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(gray)
        if ids is None or len(ids) < MIN_POINTS:
            raise DataError(
                f"found {0 if ids is None else len(ids)} ChArUco corners (need {MIN_POINTS}); "
                f"check --squares, --square-mm, --marker-mm and --dictionary"
            )
        ids = ids.ravel().astype(np.int64)
        obj = board.getChessboardCorners()[ids].astype(np.float32)
        return Detection(corners.reshape(-1, 2).astype(np.float32), obj, ids, size)
    pattern = spec.inner_corners
    found, corners = cv2.findChessboardCornersSB(gray, pattern, flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
    if not found:
        found, corners = cv2.findChessboardCorners(
            gray, pattern, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        )
        if found:
            corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), _SUBPIX_CRITERIA)
    if not found:
        raise DataError(
            f"no {pattern[0]}x{pattern[1]}-corner chessboard found; check --squares (it counts squares, not corners)"
        )
    ids = np.arange(pattern[0] * pattern[1])
    return Detection(corners.reshape(-1, 2).astype(np.float32), spec.chessboard_points(), ids, size)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole camera with OpenCV distortion.

    camera_matrix : (3, 3) K in px; distortion : (5,) k1, k2, p1, p2, k3; image_size : (width, height).
    """

    camera_matrix: np.ndarray
    distortion: np.ndarray
    image_size: tuple

    fx = property(lambda self: float(self.camera_matrix[0, 0]))
    fy = property(lambda self: float(self.camera_matrix[1, 1]))
    cx = property(lambda self: float(self.camera_matrix[0, 2]))
    cy = property(lambda self: float(self.camera_matrix[1, 2]))


@dataclass(frozen=True)
class CameraCalibration:
    """Result of `calibrate_camera`.

    intrinsics : the fit on the views kept; rms_px : RMS reprojection error of the kept points;
    names : (n_views,) names as given; view_rms_px : (n_views,) RMS per view under the final
    intrinsics (rejected views included, re-posed); used : (n_views,) bool;
    rejected : {name: reason}; points_rejected : number of single points dropped;
    rotations, translations : {name: (3, 3), (3,) mm} board -> camera of the kept views;
    std : {fx, fy, cx, cy, k1, ...} standard deviations from calibrateCameraExtended (px);
    cross_validation_px : {mean, max} distance between the projections of the two
    half-set calibrations over the image (see docs/calibration.md), or None with under 2*MIN_VIEWS views;
    residuals : {name: (n, 2)} point residuals (projected - detected, px) of every view.
    """

    intrinsics: Intrinsics
    rms_px: float
    names: tuple
    view_rms_px: np.ndarray
    used: np.ndarray
    rejected: dict
    points_rejected: int
    rotations: dict = field(repr=False)
    translations: dict = field(repr=False)
    std: dict = field(repr=False)
    cross_validation_px: dict | None = field(repr=False)
    residuals: dict = field(repr=False)


def quality_warnings(calibration):
    """Sentences for every figure of a `CameraCalibration` beyond its bound (empty when well determined)."""
    k, std, cv = calibration.intrinsics, calibration.std, calibration.cross_validation_px
    width, height = k.image_size
    warnings = []
    if cv and cv["mean"] > MAX_CROSS_CHECK_SHARE * math.hypot(width, height):
        warnings.append(
            f"the two half-set calibrations disagree by {cv['mean']:.1f} px on average (bound "
            f"{MAX_CROSS_CHECK_SHARE * math.hypot(width, height):.1f} px, {100 * MAX_CROSS_CHECK_SHARE:g}% of "
            "the image diagonal)"
        )
    for name, f in (("fx", k.fx), ("fy", k.fy)):
        if std and std.get(name) is not None and std[name] > MAX_FOCAL_STD_SHARE * f:
            warnings.append(f"{name} = {f:.1f} +- {std[name]:.1f} px (bound {100 * MAX_FOCAL_STD_SHARE:g}% of it)")
    for name in ("cx", "cy"):
        if std and std.get(name) is not None and std[name] > MAX_CENTRE_STD_SHARE * min(width, height):
            warnings.append(
                f"{name} +- {std[name]:.1f} px (bound {MAX_CENTRE_STD_SHARE * min(width, height):.1f} px, "
                f"{100 * MAX_CENTRE_STD_SHARE:g}% of the image's smaller side)"
            )
    if warnings:
        warnings[-1] += "; badly determined: take more photos of the board, tilted and filling the frame"
    return warnings


def reprojection_residuals(detection, rvec, tvec, intrinsics):
    """Projected minus detected image points (n, 2) px for one view."""
    proj, _ = cv2.projectPoints(detection.object_points, rvec, tvec, intrinsics.camera_matrix, intrinsics.distortion)
    return proj.reshape(-1, 2) - detection.image_points


def _robust_sigma(values):
    values = np.asarray(values, dtype=np.float64)
    return 1.4826 * np.median(np.abs(values - np.median(values)))


def _fit(detections, size, with_std=False):
    try:
        return _fit_opencv(detections, size, with_std)
    except cv2.error as e:
        raise DataError(
            f"camera calibration failed on these views ({e.err}); take more photos with the board at different angles"
        ) from e


def _fit_opencv(detections, size, with_std):
    objs = [d.object_points for d in detections]
    imgs = [d.image_points.reshape(-1, 1, 2) for d in detections]
    if with_std:
        rms, k, dist, rvecs, tvecs, std_in, _, _ = cv2.calibrateCameraExtended(
            objs, imgs, size, None, None, criteria=_CALIB_CRITERIA
        )
        std = std_in.ravel()
    else:
        rms, k, dist, rvecs, tvecs = cv2.calibrateCamera(objs, imgs, size, None, None, criteria=_CALIB_CRITERIA)
        std = None
    return Intrinsics(k, dist.ravel()[:5].copy(), size), float(rms), rvecs, tvecs, std


def _pose(detection, intrinsics):
    ok, rvec, tvec = cv2.solvePnP(
        detection.object_points,
        detection.image_points,
        intrinsics.camera_matrix,
        intrinsics.distortion,
        flags=cv2.SOLVEPNP_IPPE,
    )
    if not ok:
        ok, rvec, tvec = cv2.solvePnP(
            detection.object_points, detection.image_points, intrinsics.camera_matrix, intrinsics.distortion
        )
    rvec, tvec = cv2.solvePnPRefineLM(
        detection.object_points, detection.image_points, intrinsics.camera_matrix, intrinsics.distortion, rvec, tvec
    )
    return rvec, tvec


def _cross_validation(detections, size, intrinsics):
    """Mean and max distance (px) between projections of two half calibrations (even / odd views).

    Compared on a pixel grid inside the convex hull of all detected corners:
    outside it both halves extrapolate their distortion polynomials, which says
    nothing about the pixels the calibration is used for.
    """
    halves = [_fit(detections[i::2], size)[0] for i in (0, 1)]
    w, h = size
    u, v = np.meshgrid(
        np.arange(0, w, _CROSS_GRID_STEP, dtype=np.float64), np.arange(0, h, _CROSS_GRID_STEP, dtype=np.float64)
    )
    pixels = np.stack([u.ravel(), v.ravel()], axis=1)
    hull = cv2.convexHull(np.concatenate([d.image_points for d in detections]))
    inside = np.array([cv2.pointPolygonTest(hull, (float(x), float(y)), False) >= 0 for x, y in pixels])
    pixels = pixels[inside].reshape(-1, 1, 2)
    # rays through the full calibration's pixels, at unit depth, projected by each half
    rays = cv2.undistortPoints(pixels, intrinsics.camera_matrix, intrinsics.distortion).reshape(-1, 2)
    points = np.hstack([rays, np.ones((len(rays), 1))])
    zero = np.zeros(3)
    p0, p1 = (cv2.projectPoints(points, zero, zero, c.camera_matrix, c.distortion)[0].reshape(-1, 2) for c in halves)
    d = np.linalg.norm(p0 - p1, axis=1)
    return {
        "mean": float(d.mean()),
        "max": float(d.max()),
        "grid_points": int(len(d)),
        "fx_halves": [c.fx for c in halves],
        "fy_halves": [c.fy for c in halves],
    }


def calibrate_camera(detections, names=None, reject=True):
    """Intrinsic calibration from board detections of one camera, with outlier rejection.

    Parameters
    ----------
    detections : sequence of `Detection`, all of the same image size.
    names : sequence of view names (e.g. file names), default "view0", ...
    reject : drop outlier points and views by the robust rules above, refitting after each round.

    Returns a `CameraCalibration`. Raises `DataError` with fewer than `MIN_VIEWS` usable views.
    """
    detections = list(detections)
    names = tuple(names) if names is not None else tuple(f"view{i}" for i in range(len(detections)))
    if len(names) != len(detections):
        raise ValueError("calibrate_camera: one name per detection")
    if len(detections) < MIN_VIEWS:
        raise DataError(f"the board was found in {len(detections)} image(s); calibration needs at least {MIN_VIEWS}")
    sizes = {d.image_size for d in detections}
    if len(sizes) != 1:
        raise DataError(f"images have different sizes {sorted(sizes)}; calibrate one camera setting at a time")
    size = sizes.pop()
    current = list(detections)
    used = np.ones(len(detections), bool)
    rejected, points_rejected = {}, 0
    for _ in range(REJECTION_ROUNDS if reject else 0):
        idx = np.flatnonzero(used)
        intr, _, rvecs, tvecs, _ = _fit([current[i] for i in idx], size)
        res = [reprojection_residuals(current[i], r, t, intr) for i, r, t in zip(idx, rvecs, tvecs)]
        changed = False
        norms = np.concatenate([np.linalg.norm(r, axis=1) for r in res])
        limit = max(POINT_OUTLIER_SIGMAS * 1.4826 * np.median(norms), POINT_OUTLIER_FLOOR_PX)
        for i, r in zip(idx, res):
            keep = np.linalg.norm(r, axis=1) <= limit
            if not keep.all() and keep.sum() >= MIN_POINTS:
                current[i] = current[i].subset(keep)
                points_rejected += int((~keep).sum())
                changed = True
        view_rms = np.array([np.sqrt(np.mean(np.sum(r**2, axis=1))) for r in res])
        med = np.median(view_rms)
        limit = med + max(VIEW_OUTLIER_SIGMAS * _robust_sigma(view_rms), VIEW_OUTLIER_FLOOR_PX)
        order = np.argsort(-view_rms)
        for j in order:
            if view_rms[j] > limit and used.sum() > MIN_VIEWS:
                used[idx[j]] = False
                rejected[names[idx[j]]] = (
                    f"view RMS {view_rms[j]:.3f} px > {limit:.3f} px "
                    f"(median {med:.3f} + {VIEW_OUTLIER_SIGMAS:g} robust sigma)"
                )
                changed = True
        if not changed:
            break
    idx = np.flatnonzero(used)
    kept = [current[i] for i in idx]
    intr, rms, rvecs, tvecs, std = _fit(kept, size, with_std=True)
    rotations, translations, residuals = {}, {}, {}
    view_rms = np.zeros(len(detections))
    for i, name in enumerate(names):
        if used[i]:
            j = int(np.searchsorted(idx, i))
            rvec, tvec = rvecs[j], tvecs[j]
            rotations[name], translations[name] = cv2.Rodrigues(rvec)[0], tvec.ravel()
        else:
            rvec, tvec = _pose(detections[i], intr)
        # residuals of all the view's points (dropped ones too), so the picture shows what was rejected
        r = reprojection_residuals(detections[i], rvec, tvec, intr)
        residuals[name] = r
        view_rms[i] = np.sqrt(np.mean(np.sum(r**2, axis=1)))
    labels = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
    cross = _cross_validation(kept, size, intr) if len(kept) >= 2 * MIN_VIEWS else None
    return CameraCalibration(
        intrinsics=intr,
        rms_px=rms,
        names=names,
        view_rms_px=view_rms,
        used=used,
        rejected=rejected,
        points_rejected=points_rejected,
        rotations=rotations,
        translations=translations,
        std={k: float(v) for k, v in zip(labels, std)},
        cross_validation_px=cross,
        residuals=residuals,
    )


def board_pose(image, spec, intrinsics):
    """Pose of the board plane in one photo: board -> camera rotation, translation and RMS residual.

    Works when part of the board is hidden (a sample lying on the middle of a
    ChArUco board): only the corners found are used.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) BGR array; spec : `BoardSpec`; intrinsics : `Intrinsics`.

    Returns
    -------
    R : (3, 3) rotation; t : (3,) translation in mm (board origin in camera coordinates);
    residual_px : RMS reprojection error of the corners used.
    """
    detection = detect_board(image, spec)
    rvec, tvec = _pose(detection, intrinsics)
    r = reprojection_residuals(detection, rvec, tvec, intrinsics)
    return cv2.Rodrigues(rvec)[0], tvec.ravel(), float(np.sqrt(np.mean(np.sum(r**2, axis=1))))
