"""The stages of a run from the dome to a finished BTF, each a call of the stage's library function.

Stage            library function (and the command a user would type by hand)
capture          acquisition.capture_stage.capture      (btfdome capture --plan measurement ...)
calibrate-dome   calibration.sections.camera_section + pose_section on one shot of every dome camera
                                                        (btfdome calibrate camera + pose)
assemble         reprojection.assemble.assemble_session  (btfdome assemble)
compress         synthesis.compress.compress             (btfdome compress)
calibrate-photos calibration.sections.camera_section on the outside camera's board photos
rectify          reprojection.photos.rectify_photos      (btfdome rectify)
enlarge          synthesis.enlarge.enlarge               (btfdome enlarge)
evaluate         synthesis.evaluate.abrdf_rmse against [evaluation] truth (only when given)

Every value comes from a configuration checked by `pipeline.run_config` with the same parameter
objects and checks the commands use. Each stage runs in a child process of its own (`Stage.own_process`):
the child builds that stage from the same configuration and runs it. So each stage's function imports
the libraries it needs itself (a fresh process that imported all of them would spend seconds and a
few hundred MB on those it does not use).
"""

import contextlib
import dataclasses
import functools
import sys
from pathlib import Path

from btfcore.errors import InputError
from pipeline.runner import Stage

__all__ = ["dome_stages", "stage_names", "holder_spec", "capture_params", "enlarge_result"]


def holder_spec(board):
    """The ChArUco board of a [holder] section (`squares` = [columns, rows], sizes in mm)."""
    from calibration.geometric import board_spec

    return board_spec("charuco", tuple(board["squares"]), board["square_mm"], board["marker_mm"], board["dictionary"])


def capture_params(dome, plan="measurement"):
    """The `CaptureParams` of a [dome] section."""
    from acquisition.capture_stage import CaptureParams

    return CaptureParams(
        plan=plan,
        sampling=dome["sampling"],
        brackets=dome["brackets"],
        exposure_us=dome["exposure_us"],
        file_timeout_s=dome["file_timeout_s"],
        command_timeout_s=dome["command_timeout_s"],
    )


def _capture(name, config):
    d = config["dome"]
    params = capture_params(d)

    def run(runner):
        from acquisition.capture_stage import capture

        session = runner.path("session")
        resume = (session / "session.json").exists()
        return capture(params, d["port"], d["drop_dir"], session, resume=resume)[0]

    return Stage(
        name,
        run,
        ("session",),
        "capturing the sample in the dome (resumes a started session)",
        inputs=("dome.sampling", "dome.brackets", "dome.exposure_us"),
        keeps_data=True,
    )


def _one_shot_per_camera(session_dir):
    """The shot of every camera under the plan's first light at the middle exposure: (files, names)."""
    from acquisition.session import CaptureSession

    session = CaptureSession.resume(session_dir, lock=False)
    plan = session.plan
    bracket = len(plan.exposures_us) // 2
    files, names = [], []
    for v, camera in enumerate(plan.cameras):
        entry = session.entries[(v, 0, bracket)]
        files.append(session.folder / entry["file"])
        names.append(f"cam{camera:03d}")
    return files, names


def _checked(camera, config):
    """A camera calibration's result, refused when badly determined unless [checks] accepts it."""
    if camera["warnings"] and config["checks"]["uncertain_calibration"] == "refuse":
        raise InputError(
            f"{Path(camera['out']).name}: {camera['warnings'][0]} (see {Path(camera['residuals_png']).name}); "
            'or set [checks] uncertain_calibration = "accept" to go on with it'
        )
    return camera


def _calibrate_dome(name, config):
    def run(runner):
        from calibration.sections import camera_section, pose_section

        holder = holder_spec(config["holder"])
        out = runner.path("dome-calibration.json")
        if out.exists():
            out.unlink()  # redone from scratch: no section of an earlier attempt survives
        files, names = _one_shot_per_camera(runner.path("session"))
        camera = _checked(camera_section(files, holder, out, names=names), config)
        pose = pose_section(files, holder, out, names=names, expected_distance_mm=config["dome"]["radius_mm"])
        return {"camera": camera, "pose": pose}

    return Stage(
        name,
        run,
        ("dome-calibration.json",),
        "calibrating the dome cameras from the holder's markers",
        inputs=("holder", "checks", "dome.radius_mm"),
    )


def _assemble(name, config):
    s, f, h = config["sample"], config["flatfield"], config["holder"]

    def run(runner):
        from calibration.calibfile import load_calibration
        from reprojection.assemble import SampleLayout, assemble_session

        width, height = s["texels"]
        columns, rows = h["squares"]
        layout = SampleLayout.on_board((height, width), s["pitch_mm"], (rows, columns), h["square_mm"])
        return assemble_session(
            runner.path("session"),
            load_calibration(runner.path("dome-calibration.json")),
            layout,
            runner.path("sample.zarr"),
            flat_session_dir=f["session"],
            flat_radiance=f["radiance"],
            overwrite=True,
        )

    return Stage(name, run, ("sample.zarr",), "assembling the measurement", inputs=("flatfield", "holder", "sample"))


def _compress(name, config):
    def run(runner):
        from acquisition.measurement import Measurement
        from synthesis.compress import compress

        out = runner.path("sample.btf")
        stats = compress(
            Measurement(runner.path("sample.zarr")),
            out,
            components=config["synthesis"]["components"],
            overwrite=True,
        )
        return {"out": out, **stats}

    return Stage(name, run, ("sample.btf",), "compressing the sample", inputs=("synthesis.components",))


def _calibrate_photos(name, config):
    c = config["constraints"]

    def run(runner):
        from calibration.sections import camera_section

        out = runner.path("photo-calibration.json")
        if out.exists():
            out.unlink()
        return _checked(camera_section(c["calibration_photos"], holder_spec(c["holder"]), out), config)

    return Stage(
        name,
        run,
        ("photo-calibration.json",),
        "calibrating the outside camera",
        inputs=("constraints.calibration_photos", "constraints.holder", "checks"),
    )


def _rectify(name, config):
    c = config["constraints"]

    def run(runner):
        from btfcore.directions import parse_view_light
        from reprojection.geometry import TexelGrid
        from reprojection.photos import FLASH, rectify_photos

        width, height = c["texels"]
        grid = TexelGrid(height, width, config["sample"]["pitch_mm"])
        nominals = [parse_view_light(text) for text in c["nominal"]]
        lights = [p if p == FLASH else tuple(p) for p in c["light_positions"]]
        result = rectify_photos(
            c["photos"],
            nominals,
            runner.path("photo-calibration.json"),
            runner.path("sample.btf"),
            runner.path("constraints"),
            grid=grid,
            board=holder_spec(c["holder"]),
            light_positions=lights,
            sample_at=tuple(c["sample_at"]),
            correction=c["correction"],
            overwrite=True,
        )
        for warning in result["warnings"]:
            print(f"btfdome rectify: warning: {warning}", file=sys.stderr)
        return result

    return Stage(
        name,
        run,
        ("constraints",),
        "rectifying the constraint photos",
        inputs=(
            "constraints.photos",
            "constraints.nominal",
            "constraints.light_positions",
            "constraints.texels",
            "constraints.sample_at",
            "constraints.holder",
            "constraints.correction",
            "sample.pitch_mm",
        ),
    )


def enlarge_result(config, sample, constraints, out, stages, snapshots=None):
    """Enlarge `sample` (a compressed BTF) with the constraint set `constraints` to `out` by the
    configuration's [constraints] and [synthesis] values and `stages` (and `snapshots`, as
    `synthesis.enlarge.enlarge` takes them); returns enlarge's result dict (its warnings are printed on
    stderr, as `btfdome enlarge` prints them)."""
    from synthesis.btf import CompressedBTF
    from synthesis.constraints import read_constraint_set, windowed_constraint_set
    from synthesis.enlarge import EnlargeParams, enlarge

    c, s = config["constraints"], config["synthesis"]
    width, height = c["texels"]
    params = EnlargeParams(stages=stages, blend_noise=s["blend_noise"], seed=s["seed"])
    with contextlib.ExitStack() as stack:
        if params.tile_for((height, width)):
            cset = stack.enter_context(windowed_constraint_set(constraints, out))  # each tile reads its window
        else:
            cset = read_constraint_set(constraints)
        result = enlarge(
            CompressedBTF(sample),
            cset,
            out,
            size=(height, width),
            sample_at=tuple(c["sample_at"]),
            params=params,
            overwrite=True,
            snapshots=snapshots,
        )
    for warning in result["warnings"]:
        print(f"btfdome enlarge: warning: {warning}", file=sys.stderr)
    return result


def _enlarge(name, config):
    def run(runner):
        return enlarge_result(
            config,
            runner.path("sample.btf"),
            runner.path("constraints"),
            runner.path("result.btf"),
            config["synthesis"]["stages"],
        )

    return Stage(
        name,
        run,
        ("result.btf",),
        "synthesizing the whole sample's BTF",
        inputs=("constraints.texels", "constraints.sample_at", "synthesis"),
    )


def _evaluate(name, config):
    def run(runner):
        from synthesis.btf import open_source
        from synthesis.evaluate import abrdf_rmse

        return abrdf_rmse(open_source(runner.path("result.btf")), open_source(config["evaluation"]["truth"]))

    return Stage(name, run, (), "evaluating against the truth", inputs=("evaluation",))


#: The run's stages in order: the name each is known by (in run.json, the report and `--force`) and the
#: function that builds it from the configuration (with that name). `evaluate` runs only when the
#: configuration's [evaluation] names a truth.
_BUILDERS = {
    "capture": _capture,
    "calibrate-dome": _calibrate_dome,
    "assemble": _assemble,
    "compress": _compress,
    "calibrate-photos": _calibrate_photos,
    "rectify": _rectify,
    "enlarge": _enlarge,
    "evaluate": _evaluate,
}


def stage_names(evaluate=True):
    """The names of a run's stages in order, without `evaluate` unless `evaluate` (a truth is configured)."""
    return tuple(name for name in _BUILDERS if evaluate or name != "evaluate")


def dome_stages(config):
    """The stages of a run for a checked configuration (`pipeline.run_config`), each in its own process."""
    return [
        dataclasses.replace(s, run=functools.partial(_run_stage, s.name, config), own_process=True)
        for s in _stages(config)
    ]


def _run_stage(name, config, context):
    """Run the stage `name` of the configuration's stages (in the child process: a stage's own function is
    a closure, which does not travel there; its configuration does)."""
    return _BUILDERS[name](name, config).run(context)


def _stages(config):
    return [_BUILDERS[name](name, config) for name in stage_names(bool(config["evaluation"]["truth"]))]
