"""Calibration of the dome: camera geometry, colour, lights, and the calibration.json that holds them.

Depends only on `acquisition` and libraries; `reprojection` reads the results
through `load_calibration`.
"""

from calibration.calibfile import Calibration, load_calibration, update_calibration

__all__ = ["Calibration", "load_calibration", "update_calibration"]
