"""The demo: the whole pipeline on the simulated dome, from serial commands to a report.

Setup (folder DIR/setup, resumable like a run): render the large sample's
ground truth (a simulated material), start from a flat-field capture of a
uniform reference on the simulated dome, photograph the whole large sample from
outside the dome (top light/top view and nine random pairs, as in the paper)
and a calibration board, with the simulated outside camera (DNG files).
Then the run (folder DIR/run), exactly the stages of `btfdome run` for a real
dome (capture over a pseudo-terminal, calibration from the markers, assembly,
compression, rectification, enlargement), plus what only a simulation can
do: E_ref of the compressed truth, the per-stage results (to, to+ps) and the
guided-nn baseline on the same inputs, all evaluated against the truth, and
the report (DIR/report.html: `pipeline.report`, the layout of `btfdome run`'s with the truth's errors and
renders added). Every stage runs in a child process of its own, so that its memory is returned when it
ends; the simulated dome runs inside the capture stage's. So each stage's function imports the libraries
it needs itself, as those of `pipeline.dome_run` do.
"""

import json
import os
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path

from btfcore.directions import dome1_geometry
from btfcore.errors import InputError
from btfcore.storage import write_atomic
from pipeline.dome_run import dome_stages, stage_names
from pipeline.runner import Runner, Stage, check_force, read_run_record

__all__ = ["DemoSize", "DEMO_SIZES", "DEFAULT_DEMO_SIZE", "run_demo", "check_demo_folder", "DEMO_SAMPLING"]

DEMO_SAMPLING = "dome1-13"
FLAT_RADIANCE = 0.5
#: The outside camera stands this many board sides from the sample (with the lens that fills the frame):
#: the texels' actual directions then spread about 2 degrees around the pose's, 3 degrees off nominal.
OUTSIDE_DISTANCE = 8.0
#: Middle exposure of the dome's brackets.
DOME_EXPOSURE_US = 20000


@dataclass(frozen=True)
class DemoSize:
    """Large sample (texels), measured sample (texels, in its centre), exposure brackets, the dome's and the
    outside camera's (width, height) pixels (about 4 and 3 pixels per texel), and the number of board photos
    that calibrate the outside camera (docs/run.md)."""

    large: int
    sample: int
    brackets: int
    dome_camera: tuple
    outside_camera: tuple
    board_photos: int


#: "paper" (the paper's Fig. 3c, the default) has 2 brackets and 6 board photos so that `make demo` stays
#: within 10 minutes on 2 cores (docs/run.md: 3 brackets and 12 photos took 10 min 55 s, the same error).
DEMO_SIZES = {
    "tiny": DemoSize(64, 32, 1, (640, 480), (960, 720), 12),
    "small": DemoSize(128, 64, 3, (960, 720), (1600, 1200), 12),
    "paper": DemoSize(256, 128, 2, (1600, 1200), (2880, 2160), 6),
}
DEFAULT_DEMO_SIZE = "paper"


def _truth(family, size, seed, r):
    from acquisition.measurement import Measurement, Region
    from btfcore.directions import sampling
    from pipeline.outside_photos import crop_measurement
    from simulators.materials import render_measurement
    from synthesis.compress import compress

    n = size.large
    dirs = sampling(DEMO_SAMPLING).directions
    render_measurement(
        family, (n, n), dirs, dirs, r.path("truth.zarr"), seed=seed, sampling_name=DEMO_SAMPLING, overwrite=True
    )
    at = (n - size.sample) // 2
    compress(Measurement(r.path("truth.zarr")), r.path("truth.btf"), components=64, overwrite=True)
    crop_measurement(r.path("truth.zarr"), Region(at, at, size.sample, size.sample), r.path("sample-truth.zarr"))
    return {"sample_at": [at, at]}


def _flat(size, r):
    from acquisition.capture_stage import CaptureParams, capture
    from simulators.dome import RenderedShots, SimulatedDome

    source = RenderedShots(r.path("sample-truth.zarr"), camera_size=size.dome_camera, flat_radiance=FLAT_RADIANCE)
    with SimulatedDome(source, r.path("flat-drop")) as dome:
        params = CaptureParams(plan="flatfield", sampling=DEMO_SAMPLING, exposure_us=DOME_EXPOSURE_US)
        resume = r.path("flat/session.json").exists()
        return capture(params, dome.port, r.path("flat-drop"), r.path("flat"), resume=resume)[0]


def _photos(size, seed, r):
    from pipeline.outside_photos import photograph_sample

    return photograph_sample(
        r.path("truth.zarr"),
        r.folder,
        kind="random10",
        camera_size=size.outside_camera,
        board_photos=size.board_photos,
        seed=seed,
        distance_factor=OUTSIDE_DISTANCE,
    )


def _setup_stages(family, size, seed):
    """The setup's stages, each in a child process of its own (their memory is returned when they end)."""
    n = size.large
    return [
        Stage(
            "truth",
            partial(_truth, family, size, seed),
            ("truth.zarr", "truth.btf", "sample-truth.zarr"),
            f"rendering the ground truth ({family}, {n}x{n} texels, {DEMO_SAMPLING})",
            own_process=True,
        ),
        Stage(
            "flatfield",
            partial(_flat, size),
            ("flat",),
            "capturing the flat field on the simulated dome",
            own_process=True,
        ),
        Stage(
            "photos",
            partial(_photos, size, seed),
            ("photos", "board"),
            "photographing the whole sample from outside the dome",
            own_process=True,
        ),
    ]


def _on_simulated_dome(sample_truth, camera_size, drop_dir, port, run, r):
    """`run(r)` (the capture stage) with the simulated dome of the sample's truth answering on `port`, both
    in the stage's process: the dome's renderer ends with the capture."""
    from simulators.dome import RenderedShots, SimulatedDome

    port = Path(port)
    if port.is_symlink():
        os.unlink(port)  # left behind by a demo that was killed
    source = RenderedShots(sample_truth, camera_size=camera_size)
    with SimulatedDome(source, Path(drop_dir), link_path=str(port)):
        return run(r)


def _config(folder, size, setup):
    from pipeline.outside_photos import holder_dict
    from simulators.dome import holder_for
    from simulators.materials import TEXEL_PITCH_MM
    from synthesis.enlarge import DEFAULT_BLEND_NOISE

    sample_mm = size.sample * TEXEL_PITCH_MM
    holder = holder_dict(holder_for((sample_mm, sample_mm)))
    photos = setup.result("photos")
    return {
        "dome": {
            "port": str(folder / "dome-port"),
            "drop_dir": str(folder / "drop"),
            "sampling": DEMO_SAMPLING,
            "brackets": size.brackets,
            "exposure_us": DOME_EXPOSURE_US,
            "file_timeout_s": 20.0,
            "command_timeout_s": 0.5,
            "radius_mm": 1000 * dome1_geometry().radius_m,  # where the simulated dome's cameras stand
        },
        "flatfield": {"session": str(setup.path("flat")), "radiance": FLAT_RADIANCE},
        "holder": holder,
        "sample": {"texels": [size.sample, size.sample], "pitch_mm": TEXEL_PITCH_MM},
        "constraints": {
            "photos": photos["photos"],
            "nominal": photos["nominal"],
            "light_positions": photos["light_positions"],
            "calibration_photos": sorted(str(p) for p in setup.path("board").glob("*.dng")),
            "texels": [size.large, size.large],
            "sample_at": setup.result("truth")["sample_at"],
            "holder": photos["holder"],
            "correction": "exact",
        },
        "synthesis": {"components": 64, "stages": "full", "blend_noise": DEFAULT_BLEND_NOISE, "seed": 0},
        "evaluation": {"truth": str(setup.path("truth.zarr"))},
        # the demo measures its true error against the truth, so it goes on and shows what a warning costs
        "checks": {"uncertain_calibration": "accept"},
    }


def _score(path, truth):
    from synthesis.btf import CompressedBTF
    from synthesis.evaluate import abrdf_rmse, blur_measure

    btf = CompressedBTF(path)
    return {"abrdf_rmse": abrdf_rmse(btf, truth, progress=False)["abrdf_rmse"], "blur": blur_measure(btf, truth)}


#: The demo's Texture Optimization results beside the full one, written by its enlargement as snapshots.
_SNAPSHOTS = {"to": "result-to.btf", "to+ps": "result-to-ps.btf"}


def _enlarge_with_snapshots(config, r):
    """The run's enlargement, also writing the 'to' and 'to+ps' results (the same BTFs as enlargements
    with those stages, from the full run's own intermediate results: no second synthesis)."""
    from pipeline.dome_run import enlarge_result

    snapshots = {stage: r.path(name) for stage, name in _SNAPSHOTS.items()}
    stages = config["synthesis"]["stages"]
    return enlarge_result(config, r.path("sample.btf"), r.path("constraints"), r.path("result.btf"), stages, snapshots)


def _guided_nn(r):
    import numpy as np

    from synthesis.baselines import guided_nn, write_eigen_textures
    from synthesis.btf import CompressedBTF
    from synthesis.constraints import read_constraint_set

    sample = CompressedBTF(r.path("sample.btf"))
    cset = read_constraint_set(r.path("constraints"))
    z = np.moveaxis(np.asarray(sample.SV), 0, 2)
    write_eigen_textures(r.path("guided-nn.btf"), sample, guided_nn(sample, cset, z), overwrite=True)
    return {}


def _scores(setup_folder, r):
    from acquisition.measurement import Measurement
    from synthesis.btf import CompressedBTF
    from synthesis.evaluate import abrdf_rmse

    truth = Measurement(setup_folder / "truth.zarr")
    e_ref = abrdf_rmse(CompressedBTF(setup_folder / "truth.btf"), truth, progress=False)["abrdf_rmse"]
    results = {"E_ref": e_ref}
    for method, name in (
        ("guided-nn", "guided-nn.btf"),
        ("to", "result-to.btf"),
        ("to+ps", "result-to-ps.btf"),
        ("full", "result.btf"),
    ):
        results[method] = _score(r.path(name), truth)
    return results


def _report(setup_folder, title, r):
    from acquisition.measurement import Measurement
    from pipeline.report import write_report
    from viewer import export_site, prepare

    s = r.result("scores")
    errors = [{"method": "E_ref (compressed truth)", "abrdf_rmse": s["E_ref"], "x_eref": "1.00", "blur": None}]
    errors += [
        {
            "method": m,
            "abrdf_rmse": s[m]["abrdf_rmse"],
            "x_eref": f"{s[m]['abrdf_rmse'] / s['E_ref']:.2f}",
            "blur": s[m]["blur"],
        }
        for m in ("guided-nn", "to", "to+ps", "full")
    ]
    estimate = r.result("enlarge").get("estimated_abrdf_rmse")
    if estimate is not None:
        errors.append(
            {
                "method": "full, estimated by enlarge from the sample alone (no truth)",
                "abrdf_rmse": estimate,
                "x_eref": f"{estimate / s['E_ref']:.2f}",
                "blur": None,
            }
        )
    site = r.folder.parent / "viewer"
    export_site(
        [prepare(r.path("result.btf"), progress=False), prepare(setup_folder / "truth.btf", progress=False)],
        site,
        overwrite=True,
    )
    setup_records = read_run_record(setup_folder / "run.json")["stages"]
    files = write_report(
        r.folder.parent,
        r.folder,
        r.records,
        title=title,
        stages={**setup_records, **r.records},
        truth=Measurement(setup_folder / "truth.zarr"),
        errors=errors,
        crop_at=(0, 0),
        viewer="viewer/index.html?geometry=plane&view=30,0&light=45,90&btf=0&compare=wipe&with=1",
        notes=[
            f"Full: {s['full']['abrdf_rmse'] / s['E_ref']:.2f} x E_ref; guided-nn "
            f"{s['guided-nn']['abrdf_rmse'] / s['E_ref']:.2f} x E_ref.",
        ],
    )
    return {"files": [str(f) for f in files] + [str(site)], "errors": errors}


def _demo_stages(setup_folder, title):
    """The demo's own stages after the run's, each in a child process of its own."""
    return [
        Stage(
            "baseline",
            _guided_nn,
            ("guided-nn.btf",),
            "the guided-nn baseline on the same sample and constraints",
            own_process=True,
        ),
        Stage("scores", partial(_scores, setup_folder), (), "errors against the truth", own_process=True),
        Stage("report", partial(_report, setup_folder, title), (), "writing the report", own_process=True),
    ]


#: The demo's sessions of the simulated dome (the flat field's, the capture's), by their first file.
_SESSIONS = ("setup/flat/session.json", "run/session/session.json")


def _what_it_holds(folder):
    """A few words on what `folder` (not empty, no demo) holds: its btfdome kind when a marker file or a zarr
    store's format attribute tells it cheaply, else its first entries."""
    for marker, kind in (
        ("session.json", "a capture session"),
        ("run.json", "a btfdome run folder"),
        ("constraints.json", "a constraint set"),
    ):
        if (folder / marker).is_file():
            return kind
    try:
        import zarr

        fmt = zarr.open_group(str(folder), mode="r").attrs.get("format")
    except Exception:
        fmt = None
    kinds = {"btfdome.measurement": "a btfdome measurement", "btfdome.btf": "a compressed BTF"}
    if fmt:
        return kinds.get(fmt, f"a zarr store of format {fmt!r}")
    names = sorted(p.name for p in folder.iterdir())
    return f"{len(names)} entries ({', '.join(names[:3])}{', ...' if len(names) > 3 else ''})"


def check_demo_folder(out, setup_config):
    """Refuse (`InputError`, one line) a folder `out` that the demo with `setup_config` ({family, size, seed})
    must not write into: a file, a folder that holds something else, or a demo of another family, size or
    seed whose simulated dome has shot (its sessions hold the old material's shots, which every later stage
    would mix with the new truth), or a demo whose setup's record is gone (it held those values). Made before
    any stage runs, so that a refused demo has replaced nothing; a damaged run record is refused here too. A
    new or empty folder, or a demo of the same values, passes."""
    out = Path(out)
    if not out.exists():
        return
    if not out.is_dir():
        raise InputError(f"--out {out} is a file; choose a new or empty folder for the demo")
    if not any(out.iterdir()):
        return
    if not (out / "setup" / "run.json").is_file():
        if (out / "run" / "run.json").is_file():
            read_run_record(out / "run" / "run.json")
            missing = "setup/run.json" if (out / "setup").is_dir() else "setup/"
            found = ", ".join(name for name in ("run/", "report.html", "summary.json") if (out / name).exists())
            raise InputError(
                f"--out {out} holds a demo ({found}) whose {missing} is missing: it recorded the --family, --size "
                f"and --seed of the material its shots show; put it back, choose another --out, or remove {out} "
                "to start over"
            )
        raise InputError(
            f"--out {out} holds {_what_it_holds(out)}, not a demo; choose a new or empty folder for the demo"
        )
    before = read_run_record(out / "setup" / "run.json")["config"]
    if (out / "run" / "run.json").is_file():
        read_run_record(out / "run" / "run.json")
    changed = [key for key in setup_config if before.get(key) != setup_config[key]]
    if changed and any((out / session).is_file() for session in _SESSIONS):
        was = " ".join(f"--{key} {before.get(key)}" for key in changed)
        now = " ".join(f"--{key} {setup_config[key]}" for key in changed)
        raise InputError(
            f"--out {out} holds the demo of {was} with the shots of its simulated dome; {now} needs new shots: "
            f"choose another --out (or remove {out} to start over)"
        )


def run_demo(out, family="wood", size=DEFAULT_DEMO_SIZE, seed=1, force=None, log=None):
    """Run (or resume) the demo in folder `out` (refused first: a `force` that names none of the run's
    stages, and what `check_demo_folder` says); returns the summary also written to DIR/summary.json."""
    out = Path(out)
    demo_size = DEMO_SIZES[size]
    title = (
        f"btfdome demo: {family}, {demo_size.large}x{demo_size.large} texels from its "
        f"{demo_size.sample}x{demo_size.sample} centre measured on the simulated dome ({DEMO_SAMPLING})"
    )
    own_stages = _demo_stages(out / "setup", title)
    # The run's stages are built from the setup's results, but their names are known now (the demo always
    # evaluates against its truth): an unknown --force is refused before the setup spends minutes.
    check_force(force, stage_names(evaluate=True) + tuple(s.name for s in own_stages))
    setup_config = {"family": family, "size": size, "seed": seed}
    check_demo_folder(out, setup_config)
    setup = Runner(out / "setup", _setup_stages(family, demo_size, seed), setup_config, log=log)
    setup.run()
    config = _config(out / "run", demo_size, setup)
    dome = config["dome"]
    replaced = {
        "capture": lambda s: replace(
            s,
            run=partial(
                _on_simulated_dome,
                setup.path("sample-truth.zarr"),
                demo_size.dome_camera,
                dome["drop_dir"],
                dome["port"],
                s.run,
            ),
        ),
        "enlarge": lambda s: replace(
            s, run=partial(_enlarge_with_snapshots, config), outputs=s.outputs + tuple(_SNAPSHOTS.values())
        ),
    }
    stages = [replaced.get(s.name, lambda s: s)(s) for s in dome_stages(config)]
    runner = Runner(out / "run", stages + own_stages, config, force=force, log=log)
    records = runner.run()
    scores = records["scores"]["result"]
    summary = {
        "family": family,
        "size": size,
        "report": str(out / "report.html"),
        "E_ref": scores["E_ref"],
        "errors": {m: scores[m] for m in ("guided-nn", "to", "to+ps", "full")},
        "full_x_eref": scores["full"]["abrdf_rmse"] / scores["E_ref"],
        "stages": {
            k: {"seconds": v["seconds"], "cpu_seconds": v.get("cpu_seconds"), "peak_rss_mb": v["peak_rss_mb"]}
            for k, v in {**setup.records, **records}.items()
        },
    }
    write_atomic(out / "summary.json", json.dumps(summary, indent=1) + "\n")
    return summary
