"""The run report: `report.html` (self-contained, images embedded) plus the PNG files beside it.

Figures (as the paper's Fig. 6 and Table 1): the result and the reference
rendered flat and on a cylinder at several view/light pairs including grazing
ones, zoomed contrast-enhanced crops, difference images; the error table
(E_ref and each stage against the truth, with the blur measure); timings and
peak memory per stage; the calibration summary.
"""

import base64
import html
from pathlib import Path

import numpy as np

from btfcore.directions import from_theta_phi
from btfcore.images import write_png
from btfcore.storage import write_atomic
from synthesis.render import LUMA, auto_exposure, render_cylinder, render_flat, tonemap

__all__ = ["write_report", "RENDER_PAIRS", "render_comparison"]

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
#: Flat renders of smaller samples are enlarged (nearest texel) to at least this width.
MIN_RENDER_PX = 256
_GAP = 4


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


def _zoom(image, factor):
    return np.repeat(np.repeat(image, factor, 0), factor, 1) if factor > 1 else image


def render_comparison(result, reference, crop_at):
    """8-bit figure rows: per pair, reference | result | |difference| x gain | crops of both."""
    zoom = max(1, MIN_RENDER_PX // reference.width)
    rows = []
    for _, view, light in RENDER_PAIRS:
        v, li = from_theta_phi(*view), from_theta_phi(*light)
        ref, res = render_flat(reference, v, li), render_flat(result, v, li)
        exposure = auto_exposure(ref)
        rows.append(
            _hstack(
                [
                    _zoom(tonemap(ref, exposure), zoom),
                    _zoom(tonemap(res, exposure), zoom),
                    _zoom(tonemap(np.abs(res - ref) * DIFFERENCE_GAIN, exposure), zoom),
                    _contrast_crop(ref, crop_at),
                    _contrast_crop(res, crop_at),
                ]
            )
        )
    return _vstack(rows)


def _cylinders(result, reference, size_px):
    rows = []
    for _, light in CYLINDER_LIGHTS:
        li = from_theta_phi(*light)
        ref = render_cylinder(reference, from_theta_phi(0, 0), li, size_px)
        res = render_cylinder(result, from_theta_phi(0, 0), li, size_px)
        exposure = auto_exposure(ref)
        rows.append(_hstack([tonemap(ref, exposure), tonemap(res, exposure)]))
    return _vstack(rows)


def _img_tag(path):
    data = base64.b64encode(Path(path).read_bytes()).decode()
    return f'<img src="data:image/png;base64,{data}" alt="{html.escape(Path(path).name)}">'


def _table(headers, rows):
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in headers)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def write_report(
    folder, *, title, result, reference, errors, stages, calibration, notes=(), crop_at=(0, 0), viewer=None
):
    """Write `folder/report.html` and its PNG files; returns the list of files written.
    viewer: relative URL of the result-against-truth viewer (a `btfdome view --export` site), linked if given.

    errors: list of dicts {method, abrdf_rmse, x_eref, blur}; stages: {name: {seconds, peak_rss_mb}};
    calibration: list of (what, text) lines; result, reference: sources with image(v, l).
    """
    folder = Path(folder)
    files = {"renders": folder / "report-renders.png", "cylinders": folder / "report-cylinders.png"}
    write_png(files["renders"], render_comparison(result, reference, crop_at), overwrite=True)
    write_png(files["cylinders"], _cylinders(result, reference, max(MIN_RENDER_PX, reference.height)), overwrite=True)
    error_rows = [
        [
            e["method"],
            f"{e['abrdf_rmse']:.5f}",
            e.get("x_eref", ""),
            "" if e.get("blur") is None else f"{e['blur']:.3f}",
        ]
        for e in errors
    ]
    stage_rows = [[name, f"{r['seconds']:.1f}", f"{r['peak_rss_mb']:.0f}"] for name, r in stages.items()]
    pairs = "; ".join(f"{i + 1}: {name}" for i, (name, _, _) in enumerate(RENDER_PAIRS))
    doc = f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:2em auto}} table{{border-collapse:collapse}}
td,th{{border:1px solid #999;padding:3px 8px;text-align:right}} img{{max-width:100%}}</style></head><body>
<h1>{html.escape(title)}</h1>
{"".join(f"<p>{html.escape(n)}</p>" for n in notes)}
{_viewer_link(viewer)}
<h2>Errors (the paper's Table 1: average ABRDF RMSE, Eq. 11, linear radiance, against the truth)</h2>
{_table(["method", "ABRDF RMSE", "x E_ref", "blur (decades)"], error_rows)}
<p>E_ref: the whole truth compressed with the same number of components. Blur: RMS difference of the radially
averaged log power spectra of renders against the truth (0 = as sharp as the truth; RMSE alone rewards blur).</p>
<h2>Renders: reference | result | difference x {DIFFERENCE_GAIN:g} | zoomed crops (contrast enhanced) of both</h2>
<p>Rows: {html.escape(pairs)}. Crops: {CROP_TEXELS}x{CROP_TEXELS} texels at column {crop_at[1]}, row {crop_at[0]},
x{CROP_ZOOM}.</p>
{_img_tag(files["renders"])}
<h2>On a cylinder: reference | result</h2>
<p>Rows: {html.escape("; ".join(n for n, _ in CYLINDER_LIGHTS))}; the view and light angles in the surface frame
run from 0 to 90 degrees across the cylinder.</p>
{_img_tag(files["cylinders"])}
<h2>Stages</h2>
{_table(["stage", "seconds", "peak RSS MB"], stage_rows)}
<h2>Calibration</h2>
{_table(["what", "result"], calibration)}
</body></html>
"""
    write_atomic(folder / "report.html", doc)
    return [folder / "report.html", *files.values()]


def _viewer_link(href):
    if href is None:
        return ""
    return (
        f'<p><a href="{html.escape(href)}">The result against the truth in the browser viewer</a> '
        "(relit and turned in real time; serve this folder, e.g. <code>python -m http.server</code>, "
        "since browsers do not load its data from a file:// page).</p>"
    )
