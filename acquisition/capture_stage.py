"""The capture stage as one function: a checked `CaptureParams` -> a complete, verified session.

`btfdome capture` parses its arguments into `CaptureParams`; `btfdome run` and the demo build the
same object from their configuration, so every value is checked by one `__post_init__`.
"""

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from acquisition.cameras import DEFAULT_FILE_TIMEOUT_S, HotFolderCamera, camera_folder
from acquisition.capture import DEFAULT_MAX_ATTEMPTS, run_plan
from acquisition.controller import DEFAULT_RETRIES, DEFAULT_TIMEOUT_S, DomeController
from acquisition.plan import (
    DEFAULT_EXPOSURE_US,
    PLAN_KINDS,
    bracket_exposures,
    constraint_plan,
    flatfield_plan,
    measurement_plan,
)
from acquisition.session import CaptureSession
from btfcore.directions import sampling as named_sampling
from btfcore.errors import InputError

__all__ = ["CaptureParams", "capture"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CaptureParams:
    """What a capture needs besides the dome: the plan and the host's timeouts.

    `pairs` are (view (3,), light (3,)) unit vectors for a constraint plan, `mean_views` views (3,) lit by
    every light; times in seconds, exposures in microseconds."""

    plan: str
    sampling: str = "dome1"
    pairs: tuple = ()
    mean_views: tuple = ()
    brackets: int = 1
    exposure_us: int = DEFAULT_EXPOSURE_US
    file_timeout_s: float = DEFAULT_FILE_TIMEOUT_S
    command_timeout_s: float = DEFAULT_TIMEOUT_S
    retries: int = DEFAULT_RETRIES
    max_attempts: int = DEFAULT_MAX_ATTEMPTS
    #: the dome's light directions (n_lights, 3) in its own order, replacing those of its layout (e.g. from
    #: a Relight .lp file); `lights_source` names where they came from, for messages
    light_dirs: np.ndarray = field(default=None, repr=False)
    lights_source: str = None

    def __post_init__(self):
        if self.plan not in PLAN_KINDS:
            raise InputError(f"unknown plan '{self.plan}'; choose one of {', '.join(PLAN_KINDS)}")
        for name in ("brackets", "exposure_us", "max_attempts"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise InputError(f"{name.replace('_', '-')} must be a positive whole number, got {value!r}")
        for name in ("file_timeout_s", "command_timeout_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise InputError(f"--{name.removesuffix('_s').replace('_', '-')} must be positive")
        if isinstance(self.retries, bool) or not isinstance(self.retries, int) or self.retries < 0:
            raise InputError("--retries must be 0 or more")
        bracket_exposures(self.brackets, self.exposure_us)
        if self.plan in ("measurement", "flatfield"):
            if self.pairs or self.mean_views:
                raise InputError("--pairs and --mean-view belong to --plan constraints")
            named_sampling(self.sampling)
        elif not (self.pairs or self.mean_views):
            raise InputError("--plan constraints needs --pairs VIEW/LIGHT ... or --mean-view THETA,PHI")

    def make_plan(self, info):
        """The capture plan for the dome that `info` (its HELLO) describes."""
        cameras, lights = info.directions()
        if self.light_dirs is not None:
            if len(self.light_dirs) != info.n_lights:
                raise InputError(
                    f"{self.lights_source or 'the light directions'} lists {len(self.light_dirs)} lights, the "
                    f"dome has {info.n_lights}; give one direction per dome light, in the dome's order"
                )
            lights = np.asarray(self.light_dirs, dtype=np.float64)
        if self.plan in ("measurement", "flatfield"):
            make = measurement_plan if self.plan == "measurement" else flatfield_plan
            return make(self.sampling, cameras, lights, brackets=self.brackets, exposure_us=self.exposure_us)
        pairs = list(self.pairs) + [(view, None) for view in self.mean_views]
        return constraint_plan(pairs, cameras, lights, brackets=self.brackets, exposure_us=self.exposure_us)


def capture(params, port, drop_dir, session_dir, resume=False):
    """Run `params`' plan on the dome at `port` (a serial URL) into `session_dir`, the cameras' files
    arriving under `drop_dir`/camNNN; with `resume`, continue that session. Returns the result dict
    (the session, the plan, the loop's report and the link's statistics) and the plan."""
    if not Path(drop_dir).is_dir():
        raise InputError(
            f"--drop-dir {drop_dir} does not exist; give the folder the cameras' tethering software writes "
            "into (DROP/camNNN/)"
        )
    with DomeController(port, timeout_s=params.command_timeout_s, retries=params.retries) as controller:
        plan = params.make_plan(controller.info)
        log.info("capture plan %s: %s", plan.plan_id, plan.describe())
        if resume:
            session = CaptureSession.resume(session_dir, plan)
        else:
            session = CaptureSession.create(session_dir, plan, controller.info.as_dict())
        with session:
            cameras = {i: HotFolderCamera(i, camera_folder(drop_dir, i)) for i in sorted(set(plan.cameras))}
            report = run_plan(
                controller, session, cameras, file_timeout_s=params.file_timeout_s, max_attempts=params.max_attempts
            )
        stats = controller.stats
    result = {
        "session": str(session_dir),
        "plan": plan.kind,
        "plan_id": plan.plan_id,
        "complete": True,
        **report.as_dict(),
        "retries": stats["retries"],
        "garbled_frames": stats["garbled"],
        "commands": stats["commands"],
        "device_resets_seen": stats["resets"],
    }
    return result, plan
