import json
from pathlib import Path

import numpy as np

from acquisition.session import CaptureSession
from btfcore.errors import FormatError, InputError
from calibration.calibfile import read_calibration_json
from pipeline.runner import read_run_record
from synthesis.btf import CompressedBTF, is_ubo2014_file, open_source
from synthesis.constraints import read_constraint_set
from synthesis.ubo2014 import UBO2014File
from viewer.server import SITE_INDEX
from viewer.site import read_site

HELP = (
    "describe anything btfdome writes: a measurement, a compressed BTF, a UBO2014 file, a session, a run or demo "
    "folder, constraints, outside photographs, a viewer site, a calibration"
)
EXAMPLES = """examples:
  btfdome info wood.zarr
  btfdome info wood.btf --json
  btfdome info sessions/wood-s1        # capture session: plan, status, verified shots
  btfdome info wood.run                # btfdome run folder (or its run.json): the stages and their state
  btfdome info demo-out                # btfdome demo folder: its material, errors and stages
  btfdome info wood-ubo.btf            # UBO2014 (DFMF) file from btfdome export
  btfdome info outside                 # the photographs of btfdome photograph
  btfdome info random10/               # constraint set
  btfdome info calibration.json        # which sections it holds

A session's journal is verified as a resume verifies it (every file's checksum); a store's chunk files are
counted (a missing one is reported: zarr would read it as zeros)."""


def add_arguments(p):
    p.add_argument("path", help="measurement, compressed BTF, session, run folder, constraint set or calibration")


def _store(path):
    damaged = None
    try:
        s = open_source(path)  # counts the chunk files (about 0.1 s per 10,000)
    except FormatError as e:
        if "chunks of" not in str(e):
            raise
        damaged, s = str(e), open_source(path, check_chunks=False)  # describe it, and say what is missing
    kind = "compressed BTF" if isinstance(s, CompressedBTF) else "measurement"
    result = {
        "path": str(path),
        "kind": kind,
        "size": [s.width, s.height],
        "views": len(s.view_dirs),
        "lights": len(s.light_dirs),
        "texel_pitch_mm": s.texel_pitch_mm,
        "color_space": s.color_space,
        "provenance": s.provenance,
    }
    extra = ""
    if isinstance(s, CompressedBTF):
        result.update(components=s.components, eps=s.eps, source_region=s.attrs.get("source_region"))
        extra = f", k = {s.components}, eps = {s.eps:.3g}"
        if s.compression_error is not None:
            error = float(np.mean(s.compression_error[:], dtype=np.float64))
            result["compression_abrdf_rmse"] = error
            extra += f", compression error {error:.4g} (ABRDF RMSE)"
    summary = f"{path}: {kind}, {s.width}x{s.height} texels, {len(s.view_dirs)} views x {len(s.light_dirs)} lights"
    result["damaged"] = damaged
    return result, summary + extra + ("" if damaged is None else f"\n  DAMAGED: {damaged}")


def _ubo2014(path):
    f = UBO2014File(path)
    result = {
        "path": str(path),
        "kind": "UBO2014 file",
        "size": [f.width, f.height],
        "views": len(f.view_dirs),
        "lights": len(f.light_dirs),
        "color_model": f.color_model,
        "components": [c.k for c in f.channels],
    }
    summary = (
        f"{path}: UBO2014 (DFMF) file, {f.width}x{f.height} texels, {len(f.view_dirs)} views x "
        f"{len(f.light_dirs)} lights, colour model {f.color_model}, components {'/'.join(str(c.k) for c in f.channels)}"
        f" per channel ('btfdome import {path.name} --out NAME.btf' converts it)"
    )
    return result, summary


def _demo(path):
    try:
        summary = json.loads((path / "summary.json").read_text())
    except (OSError, json.JSONDecodeError):
        raise FormatError(f"{path}/summary.json is not a btfdome demo summary") from None
    result, lines = _run(path / "run")
    errors = summary.get("errors", {})
    result.update(kind="demo", family=summary.get("family"), demo_size=summary.get("size"), errors=errors)
    e_ref = summary.get("E_ref")
    head = f"{path}: demo folder ({summary.get('family')}, size {summary.get('size')}), report {path / 'report.html'}"
    rows = [
        f"  {name:10s} ABRDF RMSE {e['abrdf_rmse']:.5f}"
        + (f" ({e['abrdf_rmse'] / e_ref:.2f} x E_ref)" if e_ref else "")
        for name, e in errors.items()
        if isinstance(e, dict) and "abrdf_rmse" in e
    ]
    return result, "\n".join([head, *rows, lines])


def _outside_photos(path):
    try:
        photos = json.loads((path / "outside.json").read_text())
        result = {
            "path": str(path),
            "kind": "outside photographs",
            "photos": len(photos["photos"]),
            "board_photos": len(photos["calibration_photos"]),
            "nominal": photos["nominal"],
            "holder": photos["holder"],
            "sample_truth": photos.get("sample_truth"),
            "sample_at": photos.get("sample_at"),
        }
    except (OSError, json.JSONDecodeError, KeyError, TypeError):
        raise FormatError(f"{path}/outside.json is not the record of btfdome photograph") from None
    truth = "" if result["sample_truth"] is None else f", the sample's truth at {result['sample_at']}"
    return result, (
        f"{path}: outside photographs (btfdome photograph), {result['photos']} constraint photos at "
        f"{', '.join(result['nominal'])}, {result['board_photos']} board photos{truth}"
    )


def _viewer_site(path):
    files = read_site(path)
    names = [b["name"] for b in json.loads(files[SITE_INDEX][1])["btfs"]]
    size = sum(len(data) for _, data in files.values())
    result = {"path": str(path), "kind": "viewer site", "btfs": names, "files": len(files), "bytes": size}
    return result, (
        f"{path}: viewer site (btfdome view --export) of {len(names)} BTF(s) ({', '.join(names)}), {len(files)} "
        f"files, {size / 1e6:.1f} MB; serve it with btfdome view {path}"
    )


#: What `btfdome info` describes, for the message about anything else.
KINDS = (
    "measurements and compressed BTFs (zarr), UBO2014 .btf files, capture sessions, runs, constraint sets, "
    "demo folders, outside photographs, viewer sites and calibration .json files"
)


def _session(path):
    session = CaptureSession.resume(path, lock=False)
    plan, meta = session.plan, session.meta
    planned, verified = len(plan.shots()), len(session.entries)
    result = {
        "path": str(path),
        "kind": "capture session",
        "status": meta.get("status"),
        "plan": plan.kind,
        "plan_id": plan.plan_id,
        "sampling": plan.sampling,
        "shots_planned": planned,
        "shots_verified": verified,
        "dome": meta.get("dome"),
        "created": meta.get("created"),
        "updated": meta.get("updated"),
    }
    return result, f"{path}: capture session, {meta.get('status')}; {plan.describe()}; {verified} of {planned} verified"


def _run(path):
    state = read_run_record(path / "run.json")
    stages = {name: record.get("status") for name, record in state["stages"].items()}
    result = {"path": str(path), "kind": "run", "software": state.get("software"), "stages": state["stages"]}
    lines = [f"{path}: run folder, {len(stages)} stage(s) recorded"]
    lines += [
        f"  {name:16s} {r.get('status', '?'):8s} {r.get('seconds', 0):8.1f} s  {r.get('peak_rss_mb', 0):7.0f} MB"
        for name, r in state["stages"].items()
    ]
    return result, "\n".join(lines)


def _constraints(path):
    cset = read_constraint_set(path)
    kinds = [c.kind for c in cset.constraints]
    result = {
        "path": str(path),
        "kind": "constraint set",
        "size": [cset.size[1], cset.size[0]],
        "constraints": len(cset),
        "kinds": {k: kinds.count(k) for k in sorted(set(kinds))},
        "provenance": cset.provenance,
    }
    counts = ", ".join(f"{n} {k}" for k, n in result["kinds"].items())
    return result, f"{path}: constraint set, {cset.size[1]}x{cset.size[0]} texels, {len(cset)} constraints ({counts})"


def _calibration(path):
    doc = read_calibration_json(path)
    sections = sorted(k for k in doc if k not in ("format", "format_version", "software"))
    result = {"path": str(path), "kind": "calibration", "sections": sections}
    return result, f"{path}: calibration, sections {', '.join(sections) or '(none)'}"


def run(args):
    path = Path(args.path)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    for marker, describe in (
        ("session.json", _session),
        ("run.json", _run),
        ("constraints.json", _constraints),
        ("summary.json", _demo),
        ("outside.json", _outside_photos),
        (SITE_INDEX, _viewer_site),
    ):
        if path.is_dir() and (path / marker).is_file():
            return describe(path)
    if path.is_file() and path.name == "run.json":
        return _run(path.parent)
    if is_ubo2014_file(path):
        return _ubo2014(path)
    if path.is_file() and path.suffix == ".json":
        try:
            return _calibration(path)
        except FormatError:
            raise FormatError(f"{path} is not a btfdome calibration file") from None
    if path.is_file():
        raise FormatError(f"{path} is a file of no kind btfdome info describes ({KINDS})")
    return _store(path)
