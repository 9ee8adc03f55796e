"""The stages of a run from the dome to a finished BTF, each one `btfdome` command on the run folder.

Stage            command (what a user would type by hand)
capture          btfdome capture --plan measurement ... --session RUN/session [--resume]
calibrate-dome   btfdome calibrate camera + pose on one shot of every dome camera -> RUN/dome-calibration.json
assemble         btfdome assemble RUN/session ... -> RUN/sample.zarr
compress         btfdome compress RUN/sample.zarr -> RUN/sample.btf
calibrate-photos btfdome calibrate camera on the board photos of the outside camera -> RUN/photo-calibration.json
rectify          btfdome rectify the constraint photos -> RUN/constraints
enlarge          btfdome enlarge RUN/sample.btf RUN/constraints -> RUN/result.btf
evaluate         btfdome evaluate RUN/result.btf against [evaluation] truth (only when given)
"""

from acquisition.session import CaptureSession
from pipeline.runner import Stage

__all__ = ["invoke", "dome_stages", "board_args"]


def invoke(argv):
    """Run one `btfdome` command in this process; returns its result dict, raises its errors."""
    from pipeline.cli import run_command  # the command line imports the commands, which import this module

    return run_command(argv)[0]


def board_args(board, kind=True):
    """The ChArUco board's command-line arguments (`--board charuco` too unless `kind` is false)."""
    args = ["--board", "charuco"] if kind else []
    args += [
        "--squares",
        f"{board['squares'][0]}x{board['squares'][1]}",
        "--square-mm",
        board["square_mm"],
        "--dictionary",
        board["dictionary"],
    ]
    if board.get("marker_mm") is not None:
        args += ["--marker-mm", board["marker_mm"]]
    return args


def _capture(config):
    d = config["dome"]

    def run(runner):
        session = runner.path("session")
        resume = (session / "session.json").exists()
        return invoke(
            [
                "capture",
                "--port",
                d["port"],
                "--drop-dir",
                d["drop_dir"],
                "--plan",
                "measurement",
                "--sampling",
                d["sampling"],
                "--brackets",
                d["brackets"],
                "--exposure-us",
                d["exposure_us"],
                "--file-timeout",
                d["file_timeout_s"],
                "--command-timeout",
                d["command_timeout_s"],
                "--session",
                session,
            ]
            + (["--resume"] if resume else [])
        )

    return Stage("capture", run, ("session",), "capturing the sample in the dome (resumes a started session)")


def _one_shot_per_camera(session_dir):
    """The shot of every camera under the plan's first light at the middle exposure: (files, names)."""
    session = CaptureSession.resume(session_dir, lock=False)
    plan = session.plan
    bracket = len(plan.exposures_us) // 2
    files, names = [], []
    for v, camera in enumerate(plan.cameras):
        entry = session.entries[(v, 0, bracket)]
        files.append(session.folder / entry["file"])
        names.append(f"cam{camera:03d}")
    return files, names


def _calibrate_dome(config):
    holder = board_args(config["holder"])

    def run(runner):
        out = runner.path("dome-calibration.json")
        if out.exists():
            out.unlink()  # redone from scratch: no section of an earlier attempt survives
        files, names = _one_shot_per_camera(runner.path("session"))
        camera = invoke(["calibrate", "camera", *files, *holder, "--out", out])
        pose = invoke(["calibrate", "pose", *files, "--names", *names, *holder, "--out", out])
        return {"camera": camera, "pose": pose}

    return Stage(
        "calibrate-dome", run, ("dome-calibration.json",), "calibrating the dome cameras from the holder's markers"
    )


def _assemble(config):
    s, f, h = config["sample"], config["flatfield"], config["holder"]

    def run(runner):
        return invoke(
            [
                "assemble",
                runner.path("session"),
                "--calibration",
                runner.path("dome-calibration.json"),
                "--flat-session",
                f["session"],
                "--flat-radiance",
                f["radiance"],
                "--texels",
                f"{s['texels'][0]}x{s['texels'][1]}",
                "--pitch-mm",
                s["pitch_mm"],
                "--squares",
                f"{h['squares'][0]}x{h['squares'][1]}",
                "--square-mm",
                h["square_mm"],
                "--out",
                runner.path("sample.zarr"),
                "--overwrite",
            ]
        )

    return Stage("assemble", run, ("sample.zarr",), "assembling the measurement")


def _compress(config):
    def run(runner):
        return invoke(
            [
                "compress",
                runner.path("sample.zarr"),
                "--components",
                config["synthesis"]["components"],
                "--out",
                runner.path("sample.btf"),
                "--overwrite",
            ]
        )

    return Stage("compress", run, ("sample.btf",), "compressing the sample")


def _calibrate_photos(config):
    c = config["constraints"]

    def run(runner):
        out = runner.path("photo-calibration.json")
        if out.exists():
            out.unlink()
        return invoke(["calibrate", "camera", *c["calibration_photos"], *board_args(c["holder"]), "--out", out])

    return Stage("calibrate-photos", run, ("photo-calibration.json",), "calibrating the outside camera")


def _rectify(config):
    c = config["constraints"]

    def run(runner):
        args = [
            "rectify",
            *c["photos"],
            "--calibration",
            runner.path("photo-calibration.json"),
            "--sample",
            runner.path("sample.btf"),
            "--nominal",
            *c["nominal"],
            "--texels",
            f"{c['texels'][0]}x{c['texels'][1]}",
            "--pitch-mm",
            config["sample"]["pitch_mm"],
            "--sample-at",
            f"{c['sample_at'][0]},{c['sample_at'][1]}",
            *[f"--light-position={_light(p)}" for p in c["light_positions"]],
            *board_args(c["holder"], kind=False),
            "--correction",
            c["correction"],
            "--out",
            runner.path("constraints"),
            "--overwrite",
        ]
        return invoke(args)

    return Stage("rectify", run, ("constraints",), "rectifying the constraint photos")


def _light(position):
    return position if position == "flash" else ",".join(map(str, position))


def enlarge_args(config, sample, constraints, out, stages):
    c, s = config["constraints"], config["synthesis"]
    return [
        "enlarge",
        sample,
        constraints,
        "--size",
        f"{c['texels'][0]}x{c['texels'][1]}",
        "--sample-at",
        f"{c['sample_at'][0]},{c['sample_at'][1]}",
        "--stages",
        stages,
        "--blend-noise",
        s["blend_noise"],
        "--seed",
        s["seed"],
        "--out",
        out,
        "--overwrite",
    ]


def _enlarge(config):
    def run(runner):
        return invoke(
            enlarge_args(
                config,
                runner.path("sample.btf"),
                runner.path("constraints"),
                runner.path("result.btf"),
                config["synthesis"]["stages"],
            )
        )

    return Stage("enlarge", run, ("result.btf",), "synthesizing the whole sample's BTF")


def _evaluate(config):
    def run(runner):
        return invoke(["evaluate", runner.path("result.btf"), "--reference", config["evaluation"]["truth"]])

    return Stage("evaluate", run, (), "evaluating against the truth")


def dome_stages(config):
    """The stages of a run for a checked configuration (`pipeline.run_config`)."""
    stages = [
        _capture(config),
        _calibrate_dome(config),
        _assemble(config),
        _compress(config),
        _calibrate_photos(config),
        _rectify(config),
        _enlarge(config),
    ]
    if config["evaluation"]["truth"]:
        stages.append(_evaluate(config))
    return stages
