"""The report of a run: `report.html` (self-contained, images embedded) and its PNG files beside it.

One layout serves `btfdome run` (no truth) and `btfdome demo` (a simulation, whose truth adds the errors
against it), from the run folder's files (sample.btf, constraints/, result.btf) and its stage records:
- the result's figures (`run_figures`): the output BTF and its size, the enlargement's own estimate of
  its error (no truth needed), capture, calibrations, assembly, compression, rectification, and the
  warnings of every stage; with a truth the error table (the paper's Table 1);
- renders at RENDER_PAIRS (as the paper's Fig. 6): the measured sample beside the result at the same
  texel scale, and with a truth the truth, their difference and zoomed contrast-enhanced crops;
- every constraint photo beside the result rendered at the photo's nominal view and light, and their
  difference: the result must reproduce the photos; their relative RMS difference over valid texels;
- on a cylinder (view and light angles from 0 to 90 degrees across it): the sample or the truth, and
  the result;
- per-stage wall time, CPU seconds and peak resident memory (the process tree); the calibrations' quality
  with their residual plots.
Every file is written atomically; the report reads the run's outputs and never changes them.
"""

import base64
import html
import math
import os
from pathlib import Path

import numpy as np

from btfcore.directions import from_theta_phi, to_theta_phi
from btfcore.images import write_png
from btfcore.storage import write_atomic
from pipeline.runner import read_run_record
from synthesis.btf import CompressedBTF, open_source
from synthesis.constraints import read_constraint_set
from synthesis.correction import describe_correction
from synthesis.render import LUMA, auto_exposure, render_cylinder, render_flat, tonemap

__all__ = [
    "write_report",
    "write_run_report",
    "run_figures",
    "run_warnings",
    "render_comparison",
    "constraint_comparison",
    "relative_difference",
    "RENDER_PAIRS",
]

#: (name, view (theta, phi), light (theta, phi)) in degrees.
RENDER_PAIRS = (
    ("top view, top light", (0, 0), (0, 0)),
    ("top view, grazing light 75 deg", (0, 0), (75, 30)),
    ("oblique view 45 deg, light 45 deg opposite", (45, 0), (45, 180)),
    ("grazing view 60 deg, light 30 deg", (60, 90), (30, 270)),
)
CYLINDER_LIGHTS = (("light from the front", (0, 0)), ("light from the side, 60 deg", (60, 0)))
DIFFERENCE_GAIN = 5.0
CROP_TEXELS = 32
CROP_ZOOM = 4
#: Renders of smaller results are enlarged (nearest texel) to at least this width, those of larger ones
#: reduced (texel blocks averaged in linear radiance) to at most MAX_RENDER_PX, so that a report of a
#: result of thousands of texels stays a few megabytes.
MIN_RENDER_PX = 256
MAX_RENDER_PX = 512
_GAP = 4
#: JPEG quality of the pictures embedded in report.html (the PNG files beside it keep every bit).
EMBED_JPEG_QUALITY = 90
#: The rows of `run_figures` that the report shows under its calibration heading.
_CALIBRATION_ROWS = ("dome cameras", "dome camera poses", "outside camera")
_FILES = {
    "renders": "report-renders.png",
    "constraints": "report-constraints.png",
    "cylinders": "report-cylinders.png",
}


def _hstack(images):
    h = max(i.shape[0] for i in images)
    padded = [np.pad(i, ((0, h - i.shape[0]), (0, 0), (0, 0)), constant_values=255) for i in images]
    gap = np.full((h, _GAP, 3), 255, np.uint8)
    parts = []
    for p in padded:
        parts += [p, gap]
    return np.concatenate(parts[:-1], axis=1)


def _vstack(rows):
    w = max(r.shape[1] for r in rows)
    padded = [np.pad(r, ((0, 0), (0, w - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    gap = np.full((_GAP, w, 3), 255, np.uint8)
    parts = []
    for p in padded:
        parts += [p, gap]
    return np.concatenate(parts[:-1], axis=0)


def _contrast_crop(image, at):
    """A zoomed crop, contrast stretched between its 1st and 99th luminance percentiles."""
    r, c = at
    crop = image[r : r + CROP_TEXELS, c : c + CROP_TEXELS]
    lum = crop @ LUMA
    lo, hi = np.percentile(lum, (1, 99))
    stretched = np.clip((crop - lo) / max(hi - lo, 1e-12), 0, 1)
    return np.repeat(np.repeat(tonemap(stretched, 1.0), CROP_ZOOM, 0), CROP_ZOOM, 1)


def _scale(width):
    """(zoom, shrink) of a render `width` texels wide: enlarged by whole texels or reduced by blocks."""
    return max(1, MIN_RENDER_PX // width), max(1, math.ceil(width / MAX_RENDER_PX))


def _panel(image, exposure, scale):
    """Linear radiance (H, W, 3) -> 8-bit panel at `scale` (zoom, shrink)."""
    zoom, shrink = scale
    if shrink > 1:
        h, w = image.shape[0] // shrink * shrink, image.shape[1] // shrink * shrink
        image = image[:h, :w].reshape(h // shrink, shrink, w // shrink, shrink, 3).mean(axis=(1, 3))
    panel = tonemap(image, exposure)
    return np.repeat(np.repeat(panel, zoom, 0), zoom, 1) if zoom > 1 else panel


def render_comparison(result, sample, truth=None, crop_at=(0, 0)):
    """8-bit figure, a row per RENDER_PAIRS pair: sample | result, at the result's texel scale, and with a
    `truth`: | truth | |result - truth| x gain | crops of truth and result. Sources with image(v, l)."""
    scale = _scale(result.width)
    rows = []
    for _, view, light in RENDER_PAIRS:
        v, li = from_theta_phi(*view), from_theta_phi(*light)
        measured, res = render_flat(sample, v, li), render_flat(result, v, li)
        if truth is None:
            exposure = auto_exposure(measured)
            rows.append(_hstack([_panel(measured, exposure, scale), _panel(res, exposure, scale)]))
            continue
        ref = render_flat(truth, v, li)
        exposure = auto_exposure(ref)
        panels = [measured, res, ref, np.abs(res - ref) * DIFFERENCE_GAIN]
        crops = [_contrast_crop(ref, crop_at), _contrast_crop(res, crop_at)]
        rows.append(_hstack([_panel(p, exposure, scale) for p in panels] + crops))
    return _vstack(rows)


def relative_difference(image, reference, mask=None):
    """RMS of image - reference over the valid texels (mask (H, W) bool, None: all) relative to the RMS
    of reference there; NaN where nothing is valid or the reference is black."""
    valid = np.ones(reference.shape[:2], bool) if mask is None else mask
    if not valid.any():
        return float("nan")
    ref = reference[valid].astype(np.float64)
    scale = np.sqrt(np.mean(ref**2))
    return float(np.sqrt(np.mean((image[valid] - ref) ** 2)) / scale) if scale > 0 else float("nan")


def _render_constraint(result, constraint):
    """The result as the constraint photographed it: at its nominal view and light, or for a `mean`
    constraint the mean over the result's lights at its view (linear radiance (H, W, 3))."""
    if constraint.kind == "direction":
        return render_flat(result, constraint.view, constraint.light)
    return np.mean([render_flat(result, constraint.view, light) for light in result.light_dirs], axis=0)


def constraint_comparison(result, constraints):
    """8-bit figure, a row per constraint: photo | result at the photo's nominal pair | |difference| x gain
    (invalid texels black), and a table row per constraint (number, what, valid share, relative RMS
    difference over the valid texels)."""
    scale = _scale(result.width)
    rows, table = [], []
    for i, c in enumerate(constraints.constraints):
        rendered = _render_constraint(result, c)
        valid = np.ones(c.image.shape[:2], bool) if c.mask is None else c.mask
        photo = np.where(valid[..., None], c.image, 0)
        exposure = auto_exposure(photo)
        difference = np.where(valid[..., None], np.abs(rendered - c.image), 0) * DIFFERENCE_GAIN
        rows.append(_hstack([_panel(p, exposure, scale) for p in (photo, rendered, difference)]))
        table.append(
            [i + 1, _describe(c), f"{valid.mean():.0%}", f"{relative_difference(rendered, c.image, valid):.1%}"]
        )
    return _vstack(rows), table


def _describe(constraint):
    view = "{:.1f},{:.1f}".format(*to_theta_phi(constraint.view))
    if constraint.kind == "mean":
        return f"mean over the lights, view {view}"
    return f"view {view}, light " + "{:.1f},{:.1f}".format(*to_theta_phi(constraint.light))


def _cylinders(result, reference, size_px):
    rows = []
    for _, light in CYLINDER_LIGHTS:
        li = from_theta_phi(*light)
        ref = render_cylinder(reference, from_theta_phi(0, 0), li, size_px)
        res = render_cylinder(result, from_theta_phi(0, 0), li, size_px)
        exposure = auto_exposure(ref)
        rows.append(_hstack([tonemap(ref, exposure), tonemap(res, exposure)]))
    return _vstack(rows)


def _result(records, name):
    record = records.get(name) or {}
    return record.get("result") if record.get("status") == "done" else None


def _camera_text(c):
    std, cv = c.get("std") or {}, c.get("cross_validation_px") or {}
    text = f"RMS {c['rms_px']:.3f} px over {c['views_used']} of {c['images']} images"
    if cv:
        text += f", half-set cross-check {cv['mean']:.2f} px"
    text += f", fx {c['fx']:.1f}"
    if std.get("fx") is not None:
        text += f" +- {std['fx']:.1f}"
    if std.get("cx") is not None and std.get("cy") is not None:
        text += f", principal point +- {std['cx']:.1f}, {std['cy']:.1f} px"
    return text + f"; rejected: {', '.join(c['rejected']) or 'none'}; warnings: {len(c.get('warnings', []))}"


def _btf_size_mb(path):
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file()) / 1e6


def run_figures(records):
    """The run's figures as (what, text) rows, from its stage records ({name: record}, as in run.json):
    the result, its estimated (and, with an evaluation, true) error, and each stage's figures."""
    rows = []
    enlarge = _result(records, "enlarge")
    if enlarge is not None and Path(enlarge["out"]).exists():
        btf = CompressedBTF(enlarge["out"])
        size = f"{btf.width} x {btf.height} texels"
        if btf.texel_pitch_mm:
            size += f" ({btf.width * btf.texel_pitch_mm:.0f} x {btf.height * btf.texel_pitch_mm:.0f} mm)"
        rows.append(("result", f"{enlarge['out']}: {size}, k = {btf.components}, {_btf_size_mb(btf.path):.1f} MB"))
    if enlarge is not None:
        estimate = enlarge.get("estimated_abrdf_rmse")
        rows.append(
            (
                "estimated error",
                "not estimated (no held-out border)"
                if estimate is None
                else f"ABRDF RMSE {estimate:.5f} (linear radiance; the enlargement's estimate from a held-out border "
                "of the sample, no truth needed)",
            )
        )
    evaluate = _result(records, "evaluate")
    if evaluate is not None:
        rows.append(
            (
                "error against the truth",
                f"ABRDF RMSE {evaluate['abrdf_rmse']:.5f} ({evaluate['relative']:.1%} of the truth's RMS)",
            )
        )
    capture = _result(records, "capture")
    if capture is not None:
        rows.append(
            (
                "capture",
                f"{capture['shots']} shots, {capture['reshoots']} reshoots, {capture['skipped']} kept from an "
                f"earlier attempt, {capture['rejected_files']} rejected files, {capture['retries']} retries, "
                f"{capture['garbled_frames']} garbled frames, {capture['device_resets_seen']} device resets",
            )
        )
    dome = _result(records, "calibrate-dome")
    if dome is not None:
        rows.append(("dome cameras", _camera_text(dome["camera"])))
        poses = dome["pose"]["extrinsics"].values()
        distances = [float(np.linalg.norm(p["t"])) for p in poses]
        rows.append(
            (
                "dome camera poses",
                f"{len(distances)} cameras, board distance {min(distances):.0f} to {max(distances):.0f} mm, "
                f"residual up to {max(p['residual_px'] for p in poses):.2f} px",
            )
        )
    assemble = _result(records, "assemble")
    if assemble is not None:
        w, h = assemble["size"]
        rows.append(
            (
                "assembly",
                f"{w} x {h} texels, {assemble['views']} views x {assemble['lights']} lights, "
                f"{assemble['invalid_texels']} invalid texels",
            )
        )
    compress = _result(records, "compress")
    if compress is not None:
        rows.append(
            (
                "compression",
                f"k = {compress['components']} ({compress['method']}, {compress['passes']} "
                f"pass{'' if compress['passes'] == 1 else 'es'} over the measurement)",
            )
        )
    photos = _result(records, "calibrate-photos")
    if photos is not None:
        rows.append(("outside camera", _camera_text(photos)))
    rectify = _result(records, "rectify")
    if rectify is not None and rectify["photos"]:
        p = rectify["photos"]
        rows.append(
            (
                "rectification",
                f"{rectify['constraints']} photos ({rectify['correction']} correction), valid texels "
                f"{min(x['valid_fraction'] for x in p):.0%} to {max(x['valid_fraction'] for x in p):.0%}, board "
                f"residual up to {max(x['board_residual_px'] for x in p):.2f} px, texels' views up to "
                f"{max(x['view_deviation_deg'][1] for x in p):.1f} degrees off nominal",
            )
        )
    if enlarge is not None:
        corrected = (
            f", the {describe_correction(enlarge['correction'])} learned on the held-out border"
            if enlarge.get("correction")
            else ""
        )
        rounds = len(enlarge.get("round_changes", []))
        rows.append(("enlargement", f"stages {enlarge['stages']}{corrected}, {rounds} rounds"))
    return rows


def run_warnings(records):
    """Every warning in the stage records: (stage, text)."""
    found = []
    for name, key in (("calibrate-dome", "camera"), ("calibrate-photos", None), ("enlarge", None)):
        result = _result(records, name)
        if result is not None:
            found += [(name, w) for w in (result[key] if key else result).get("warnings", [])]
    return found


def _residual_plots(records):
    plots = []
    for name, key in (("calibrate-dome", "camera"), ("calibrate-photos", None)):
        result = _result(records, name)
        if result is not None:
            png = (result[key] if key else result).get("residuals_png")
            if png and Path(png).is_file():
                plots.append(Path(png))
    return plots


def _img_tag(path, folder, picture=False):
    """The image embedded (the page is self-contained), linked to its PNG file (relative to the page's
    `folder`). A `picture` (renders, photographs) is embedded as a JPEG of quality EMBED_JPEG_QUALITY, a
    tenth of its PNG's bytes; plots stay PNG. The lossless PNG is the linked file."""
    import cv2

    path = Path(path)
    href = html.escape(Path(os.path.relpath(path, folder)).as_posix())
    kind, data = "png", path.read_bytes()
    if picture:
        ok, jpeg = cv2.imencode(".jpg", cv2.imread(str(path)), [cv2.IMWRITE_JPEG_QUALITY, EMBED_JPEG_QUALITY])
        if ok:
            kind, data = "jpeg", jpeg.tobytes()
    encoded = base64.b64encode(data).decode()
    return f'<a href="{href}"><img src="data:image/{kind};base64,{encoded}" alt="{html.escape(path.name)}"></a>'


def _table(headers, rows):
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in headers)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _stage_rows(stages):
    def cpu(r):
        return "" if r.get("cpu_seconds") is None else f"{r['cpu_seconds']:.1f}"

    return [[name, f"{r['seconds']:.1f}", cpu(r), f"{r['peak_rss_mb']:.0f}"] for name, r in stages.items()]


def write_report(
    folder, run_folder, records, *, title, stages=None, truth=None, errors=(), notes=(), crop_at=(0, 0), viewer=None
):
    """Write `folder/report.html` and its PNG files for the run in `run_folder`; returns the files written.

    records: the run's stage records ({name: record}, as in run.json); stages: the records of the stage
    table (default `records`; the demo adds its setup's); truth: a source with image(v, l) of the whole
    sample (a simulation's), which adds its renders; errors: the error table's rows against it
    ({method, abrdf_rmse, x_eref, blur}); notes: lines under the title; viewer: relative URL of a
    `btfdome view --export` site, linked if given.
    """
    folder, run_folder = Path(folder), Path(run_folder)
    result, sample = CompressedBTF(run_folder / "result.btf"), CompressedBTF(run_folder / "sample.btf")
    files = {key: folder / name for key, name in _FILES.items()}
    write_png(files["renders"], render_comparison(result, sample, truth, crop_at), overwrite=True)
    constraints_png, constraint_rows = constraint_comparison(result, read_constraint_set(run_folder / "constraints"))
    write_png(files["constraints"], constraints_png, overwrite=True)
    reference = sample if truth is None else truth
    write_png(files["cylinders"], _cylinders(result, reference, max(MIN_RENDER_PX, result.height)), overwrite=True)
    warnings = run_warnings(records)
    figures = run_figures(records)
    sections = [
        f"<h1>{html.escape(title)}</h1>",
        "".join(f"<p>{html.escape(n)}</p>" for n in notes),
        _viewer_link(viewer),
        "<h2>The result</h2>",
        _table(["what", "figures"], [r for r in figures if r[0] not in _CALIBRATION_ROWS]),
        "<h2>Warnings</h2>",
        _table(["stage", "warning"], warnings) if warnings else "<p>None.</p>",
    ]
    if errors:
        error_rows = [
            [
                e["method"],
                f"{e['abrdf_rmse']:.5f}",
                e.get("x_eref", ""),
                "" if e.get("blur") is None else f"{e['blur']:.3f}",
            ]
            for e in errors
        ]
        sections += [
            "<h2>Errors (the paper's Table 1: average ABRDF RMSE, Eq. 11, linear radiance, against the truth)</h2>",
            _table(["method", "ABRDF RMSE", "x E_ref", "blur (decades)"], error_rows),
            "<p>E_ref: the whole truth compressed with the same number of components. Blur: RMS difference of "
            "the radially averaged log power spectra of renders against the truth (0 = as sharp as the truth; "
            "RMSE alone rewards blur).</p>",
        ]
    pairs = "; ".join(f"{i + 1}: {name}" for i, (name, _, _) in enumerate(RENDER_PAIRS))
    columns = "the measured sample | the result"
    if truth is not None:
        columns += (
            f" | the truth | difference x {DIFFERENCE_GAIN:g} | zoomed crops (contrast enhanced) of the truth and "
            f"the result: {CROP_TEXELS}x{CROP_TEXELS} texels at column {crop_at[1]}, row {crop_at[0]}, x{CROP_ZOOM}"
        )
    sections += [
        f"<h2>Renders: {html.escape(columns)}</h2>",
        f"<p>Rows: {html.escape(pairs)}. The sample at the result's texel scale.</p>",
        _img_tag(files["renders"], folder, picture=True),
        f"<h2>The constraint photos: photo | the result at the photo's nominal view and light | difference x "
        f"{DIFFERENCE_GAIN:g}</h2>",
        "<p>The result must reproduce the photos; the difference counts the photos' valid texels only "
        "(relative RMS difference: RMS of result - photo over the photo's RMS).</p>",
        _table(["row", "constraint", "valid texels", "relative RMS difference"], constraint_rows),
        _img_tag(files["constraints"], folder, picture=True),
        f"<h2>On a cylinder: {'the measured sample' if truth is None else 'the truth'} | the result</h2>",
        f"<p>Rows: {html.escape('; '.join(n for n, _ in CYLINDER_LIGHTS))}; the view and light angles in the "
        "surface frame run from 0 to 90 degrees across the cylinder.</p>",
        _img_tag(files["cylinders"], folder, picture=True),
        "<h2>Stages</h2>",
        _table(
            ["stage", "seconds", "CPU seconds", "peak RSS MB"],
            _stage_rows(records if stages is None else stages),
        ),
        "<p>CPU seconds: the stage's processes together (its own child process included); peak RSS: the "
        "resident memory of the whole process tree, sampled.</p>",
        "<h2>Calibration</h2>",
        _table(["what", "figures"], [r for r in figures if r[0] in _CALIBRATION_ROWS]),
        *(_img_tag(p, folder) for p in _residual_plots(records)),
    ]
    doc = f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:2em auto}} table{{border-collapse:collapse}}
td,th{{border:1px solid #999;padding:3px 8px;text-align:right}} img{{max-width:100%}}</style></head><body>
{chr(10).join(s for s in sections if s)}
</body></html>
"""
    write_atomic(folder / "report.html", doc)
    return [folder / "report.html", *files.values()]


def write_run_report(run_folder):
    """The report of a `btfdome run` folder from its run.json, written into it; returns the files written.
    An `[evaluation] truth` of the configuration adds its renders beside the result's."""
    run_folder = Path(run_folder)
    state = read_run_record(run_folder / "run.json")
    config, records = state["config"], state["stages"]
    truth = (config.get("evaluation") or {}).get("truth")
    width, height = config["constraints"]["texels"]
    sample_w, sample_h = config["sample"]["texels"]
    title = (
        f"btfdome run {run_folder.name}: {width}x{height} texels from the {sample_w}x{sample_h} measured on the "
        f"dome ({config['dome']['sampling']})"
    )
    return write_report(run_folder, run_folder, records, title=title, truth=open_source(truth) if truth else None)


def _viewer_link(href):
    if href is None:
        return ""
    return (
        f'<p><a href="{html.escape(href)}">The result against the truth in the browser viewer</a> '
        "(relit and turned in real time; serve this folder, e.g. <code>python -m http.server</code>, "
        "since browsers do not load its data from a file:// page).</p>"
    )
