"""The capture loop: run a session's plan on a dome, shot by verified shot.

For each trigger of the plan (one light, one bracket exposure) the loop arms
the cameras still missing that shot, fires (one `EXPOSE ... ALL` when every
camera of the dome is needed, else one EXPOSE per camera), takes each camera's
complete file into the session's `incoming/`, and hands it to a verifier
thread, which decodes it, journals it and moves it into `raw/` while the dome
takes the next shots. The next pass shoots everything still missing (also files
that did not decode), at most `max_attempts` passes.

A late file must never be taken for another shot. A camera delivers its files
in the order it was fired but does not say which trigger a file answers, so a
file is taken for a shot only if it appeared after that shot's trigger while
the camera owed no file of an earlier one:
- a camera that delivers nothing within the file timeout owes that file: it
  sits out the rest of the pass, and before it is fired again its owed file is
  waited for (until `LATE_WAIT_TIMEOUTS` file timeouts after its trigger) and
  kept under the session's `late/`; one that does not come by then counts as a
  missed trigger;
- a device reset during EXPOSE fires the trigger again; as the first firing's
  outcome is unknown, each camera then owes one more file, handled alike;
- files found in a hot folder before a trigger (the camera owing nothing)
  belong to no shot and are kept under `rejected/`. Nothing is ever deleted.
"""

import logging
import threading
import time
from dataclasses import dataclass, field, fields

from acquisition.cameras import CorruptFile
from acquisition.plan import Shot
from btfcore.errors import CameraError, DeviceReset
from btfcore.progress import progress_bar
from btfcore.worker import JobThread

__all__ = ["CaptureReport", "run_plan", "DEFAULT_MAX_ATTEMPTS", "LATE_WAIT_TIMEOUTS"]

log = logging.getLogger(__name__)

DEFAULT_MAX_ATTEMPTS = 4
#: A file a camera owes is waited for until this many file timeouts after its trigger before the camera is fired
#: again. One that comes later still cannot be told from the next trigger's file (cameras number their files, but
#: a missed trigger leaves no gap), so the wait is generous; it costs time only when a trigger was really missed.
LATE_WAIT_TIMEOUTS = 3


@dataclass
class CaptureReport:
    """What one run of the loop did. `shots` counts shots journalled by this run, `skipped`
    those already verified in the session, `reshoots` shots fired again, `resets` device resets,
    `passes` the passes over the plan (a second one re-shoots files that failed verification), `late_files`
    files kept under `late/` (they came after their shot was given up), `missed_triggers` owed files that never
    came."""

    shots: int = 0
    skipped: int = 0
    reshoots: int = 0
    resets: int = 0
    rejected_files: int = 0
    late_files: int = 0
    missed_triggers: int = 0
    triggers: int = 0
    passes: int = 0
    exposure_s: float = 0.0
    seconds: float = 0.0
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def add(self, name, n=1):
        with self._lock:
            setattr(self, name, getattr(self, name) + n)

    def as_dict(self):
        return {f.name: getattr(self, f.name) for f in fields(self) if not f.name.startswith("_")}


class _Verifier:
    """A worker thread that verifies, journals and stores staged files in the order they were taken."""

    def __init__(self, session, report, bar):
        self.session, self.report, self.bar = session, report, bar
        self.error = None
        self._jobs = JobThread("verify-shots", self._handle, self._keep)

    def put(self, shot, camera, path):
        self._raise()
        self._jobs.put(shot, camera, path)

    def join(self):
        """Wait until every staged file is handled; re-raise a storage error from the worker."""
        self._jobs.join()
        self._raise()

    def close(self):
        self._jobs.close()

    def _keep(self, error):
        # e.g. a full disk: the main thread raises it at the next put or join
        self.error = self.error or error

    def _raise(self):
        if self.error is not None:
            raise self.error

    def _handle(self, shot, camera, path):
        if self.error is not None:
            return  # after a storage error the staged files wait in incoming/ for the resume
        try:
            camera.verify(path)
        except CorruptFile as e:
            log.info("%s: %s; set aside in rejected/, the shot is taken again", path.name, e)
            self.session.reject(path, str(e))
            self.report.add("rejected_files")
            return
        self.session.record(shot, camera.name, path)
        self.report.add("shots")
        self.bar.update(1)


class _OwedFiles:
    """The files cameras owe: of shots given up for lateness, and the extra files a re-fired trigger may bring.

    A camera delivers its files in the order it was fired, so whatever it delivers before it is fired again pays
    these debts, oldest first, and is kept under `late/`."""

    def __init__(self, session, report):
        self.session, self.report = session, report
        self._owed = {}  # dome camera index -> [(time.monotonic() to wait until, what), ...] oldest first

    def owe(self, camera, wait_until, what, n=1):
        if n:
            self._owed.setdefault(camera.index, []).extend([(wait_until, what)] * n)

    def settle(self, camera):
        """Wait for each file `camera` owes until its time and keep it under `late/`; one that does not come by
        then counts as a missed trigger."""
        for wait_until, what in self._owed.pop(camera.index, []):
            try:
                path = camera.collect(wait_until)
            except CameraError:
                log.info("camera %s: no file came for %s; counted as a missed trigger", camera.name, what)
                self.report.add("missed_triggers")
                continue
            log.info("%s: the late file of %s; set aside in late/", path.name, what)
            self.session.keep_late(path, f"the file of {what}, which came too late and was taken again")
            self.report.add("late_files")

    def settle_all(self, cameras):
        for index in sorted(self._owed):
            self.settle(cameras[index])


def run_plan(controller, session, cameras, *, file_timeout_s, max_attempts=DEFAULT_MAX_ATTEMPTS, progress=True):
    """Capture every shot of `session.plan` still missing. `cameras` maps dome camera index -> Camera.

    Returns a `CaptureReport`; raises `CameraError` when shots are still missing after `max_attempts`
    passes (the session keeps every verified shot and can be resumed).
    """
    plan = session.plan
    report = CaptureReport(skipped=len(plan.shots()) - len(session.remaining()))
    started = time.monotonic()
    bar = progress_bar(total=len(plan.shots()), desc="capture", unit="shot", enabled=progress)
    bar.update(report.skipped)
    verifier = _Verifier(session, report, bar)
    owed = _OwedFiles(session, report)
    try:
        while session.remaining():
            if report.passes == max_attempts:
                raise CameraError(_failure(session, cameras, max_attempts, report))
            if report.passes:
                log.info("pass %d: %d shots still missing", report.passes + 1, len(session.remaining()))
                report.add("reshoots", len(session.remaining()))
            report.passes += 1
            sitting_out = set()
            for trigger in plan.triggers():
                _shoot(
                    controller,
                    session,
                    cameras,
                    trigger,
                    verifier,
                    owed,
                    report,
                    file_timeout_s,
                    sitting_out,
                    max_attempts,
                )
            verifier.join()
        owed.settle_all(cameras)
    finally:
        verifier.close()
        bar.close()
        report.seconds = time.monotonic() - started
    return report


def _failure(session, cameras, passes, report):
    plan = session.plan
    names = sorted({cameras[plan.cameras[s.view]].name for s in session.remaining()})
    if not session.entries and not report.rejected_files:
        folders = sorted({str(c.folder.parent) for c in cameras.values()})
        return (
            f"no camera delivered any file in {passes} passes into {', '.join(folders)}/camNNN/; check that "
            "this is the folder the cameras' tethering software writes into (--drop-dir) and that the "
            "cameras are on, then run again with --resume"
        )
    return (
        f"camera(s) {', '.join(names)} delivered no usable file in {passes} passes (see rejected/reasons.txt "
        "for files that did not decode); check them and run again with --resume"
    )


def _shoot(controller, session, cameras, trigger, verifier, owed, report, file_timeout_s, sitting_out, max_resets):
    """Fire one trigger for the cameras still missing it (except those sitting out this pass) and take
    their files; a camera that delivers none joins `sitting_out` and owes its file (`owed`, `_OwedFiles`)."""
    plan = session.plan
    pending = [
        v
        for v in trigger.views
        if (v, trigger.light, trigger.bracket) not in session.entries and plan.cameras[v] not in sitting_out
    ]
    if not pending:
        return
    for v in pending:
        owed.settle(cameras[plan.cameras[v]])
    fired, resets_before = time.monotonic(), report.resets
    for _reset in range(max_resets + 1):
        for v in pending:
            for leftover in cameras[plan.cameras[v]].arm():
                log.info("%s: in the hot folder before the trigger; set aside in rejected/", leftover.name)
                session.reject(leftover, "found in the hot folder before the trigger (late or extra file)")
                report.add("rejected_files")
        try:
            _fire(controller, plan, trigger, pending)
            break
        except DeviceReset:
            log.info("the dome rebooted during light %s; firing again", plan.lights[trigger.light])
            report.add("resets")
    else:
        raise CameraError(
            f"the dome rebooted at every one of {max_resets + 1} tries of light "
            f"{plan.lights[trigger.light]}; check its power supply and run again with --resume"
        )
    report.add("triggers")
    report.add("exposure_s", trigger.exposure_us / 1e6)
    deadline = time.monotonic() + file_timeout_s
    wait_until = fired + LATE_WAIT_TIMEOUTS * file_timeout_s
    refired = report.resets - resets_before
    what = f"light {plan.lights[trigger.light]} at {trigger.exposure_us} us"
    for v in pending:
        camera = cameras[plan.cameras[v]]
        # after `refired` firings again the camera may bring that many files more; the first is this shot's either way
        owed.owe(camera, wait_until, f"{what} (fired again after a device reset)", refired)
        try:
            path = camera.collect(deadline)
        except CameraError:
            log.info("camera %s delivered no file in time; it sits out this pass", camera.name)
            sitting_out.add(plan.cameras[v])
            owed.owe(camera, wait_until, what)
            continue
        shot = Shot(v, trigger.light, trigger.bracket, trigger.exposure_us)
        verifier.put(shot, camera, session.stage(path, camera.name))


def _fire(controller, plan, trigger, views):
    light = plan.lights[trigger.light]
    dome_cameras = sorted(plan.cameras[v] for v in views)
    if dome_cameras == list(range(controller.info.n_cameras)):
        controller.expose(light, trigger.exposure_us, "ALL")
    else:
        for camera in dome_cameras:
            controller.expose(light, trigger.exposure_us, camera)
