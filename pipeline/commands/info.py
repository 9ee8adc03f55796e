from pathlib import Path

import numpy as np

from acquisition.session import CaptureSession
from btfcore.errors import FormatError, InputError
from calibration.calibfile import read_calibration_json
from pipeline.runner import read_run_record
from synthesis.btf import CompressedBTF, open_source
from synthesis.constraints import read_constraint_set

HELP = "describe anything btfdome writes: a measurement, a compressed BTF, a session, a run, constraints"
EXAMPLES = """examples:
  btfdome info wood.zarr
  btfdome info wood.btf --json
  btfdome info sessions/wood-s1        # capture session: plan, status, verified shots
  btfdome info wood.run                # btfdome run / demo folder: the stages and their state
  btfdome info random10/               # constraint set
  btfdome info calibration.json        # which sections it holds

A session's journal is verified as a resume verifies it (every file's checksum)."""


def add_arguments(p):
    p.add_argument("path", help="measurement, compressed BTF, session, run folder, constraint set or calibration")


def _store(path):
    s = open_source(path, check_chunks=False)  # metadata only: no need to walk every chunk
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
    return result, summary + extra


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
    ):
        if path.is_dir() and (path / marker).is_file():
            return describe(path)
    if path.is_file() and path.suffix == ".json":
        try:
            return _calibration(path)
        except FormatError:
            raise FormatError(f"{path} is not a btfdome calibration file") from None
    return _store(path)
