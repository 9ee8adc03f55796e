"""The capture loop: run a session's plan on a dome, shot by verified shot.

For each trigger of the plan (one light, one bracket exposure) the loop arms
the cameras still missing that shot, fires (one `EXPOSE ... ALL` when every
camera of the dome is needed, else one EXPOSE per camera), collects each file,
and journals it. A camera that delivers nothing, or a file that does not
decode, is shot again (at most `max_attempts` tries per trigger); a device
reset during EXPOSE re-fires the trigger. Files that arrive outside a shot are
kept under the session's `rejected/`, never used and never deleted.
"""

import time
from dataclasses import asdict, dataclass

from acquisition.cameras import CorruptFile
from acquisition.errors import CameraError, DeviceReset
from acquisition.plan import Shot
from acquisition.progress import progress_bar

__all__ = ["CaptureReport", "run_plan", "DEFAULT_MAX_ATTEMPTS"]

DEFAULT_MAX_ATTEMPTS = 4


@dataclass
class CaptureReport:
    """What one run of the loop did. `shots` counts shots journalled by this run, `skipped`
    those already verified in the session, `reshoots` shots fired again, `resets` device resets."""

    shots: int = 0
    skipped: int = 0
    reshoots: int = 0
    resets: int = 0
    rejected_files: int = 0
    triggers: int = 0
    exposure_s: float = 0.0
    seconds: float = 0.0

    def as_dict(self):
        return asdict(self)


def run_plan(controller, session, cameras, *, file_timeout_s, max_attempts=DEFAULT_MAX_ATTEMPTS, progress=True):
    """Capture every shot of `session.plan` still missing. `cameras` maps dome camera index -> Camera.

    Returns a `CaptureReport`; raises `CameraError` when a camera fails `max_attempts` times in a row
    (the session keeps every verified shot and can be resumed).
    """
    plan = session.plan
    report = CaptureReport(skipped=len(plan.shots()) - len(session.remaining()))
    n_dome_cameras = controller.info.n_cameras
    started = time.monotonic()
    bar = progress_bar(total=len(plan.shots()), desc="capture", unit="shot", enabled=progress)
    bar.update(report.skipped)
    try:
        for trigger in plan.triggers():
            pending = [v for v in trigger.views if (v, trigger.light, trigger.bracket) not in session.entries]
            attempt = 0
            while pending:
                if attempt == max_attempts:
                    names = ", ".join(cameras[plan.cameras[v]].name for v in pending)
                    raise CameraError(f"camera(s) {names} delivered no usable file for light {plan.lights[trigger.light]} "
                                      f"at {trigger.exposure_us} us after {max_attempts} tries; check them and "
                                      "run again with --resume")
                if attempt:
                    report.reshoots += len(pending)
                attempt += 1
                for v in pending:
                    for leftover in cameras[plan.cameras[v]].arm():
                        session.reject(leftover, "found in the hot folder before the trigger (late or extra file)")
                        report.rejected_files += 1
                try:
                    _fire(controller, plan, trigger, pending, n_dome_cameras)
                except DeviceReset:
                    report.resets += 1
                    continue
                report.triggers += 1
                report.exposure_s += trigger.exposure_us / 1e6
                deadline = time.monotonic() + file_timeout_s
                failed = []
                for v in pending:
                    camera = cameras[plan.cameras[v]]
                    try:
                        path = camera.collect(deadline)
                    except CorruptFile as e:
                        session.reject(e.path, str(e))
                        report.rejected_files += 1
                        failed.append(v)
                        continue
                    except CameraError:
                        failed.append(v)
                        continue
                    session.record(Shot(v, trigger.light, trigger.bracket, trigger.exposure_us), camera.name, path)
                    report.shots += 1
                    bar.update(1)
                pending = failed
    finally:
        bar.close()
        report.seconds = time.monotonic() - started
    return report


def _fire(controller, plan, trigger, views, n_dome_cameras):
    light = plan.lights[trigger.light]
    dome_cameras = sorted(plan.cameras[v] for v in views)
    if dome_cameras == list(range(n_dome_cameras)):
        controller.expose(light, trigger.exposure_us, "ALL")
    else:
        for camera in dome_cameras:
            controller.expose(light, trigger.exposure_us, camera)
