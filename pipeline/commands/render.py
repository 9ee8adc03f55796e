import logging
import sys
import tempfile
from pathlib import Path

import numpy as np

from btfcore.directions import Sampling, to_theta_phi
from btfcore.errors import DataError, InputError
from pipeline.commands.common import add_output, direction_type, positive_int
from synthesis.btf import CompressedBTF, open_source
from synthesis.constraint_model import COVER_TOLERANCE_DEG
from synthesis.render import describe_directions, render_flat, save_render

HELP = "render a measurement or compressed BTF as a flat sample, or on a mesh with Mitsuba 3"
EXAMPLES = """examples:
  btfdome render wood.btf --view 0,0 --light 75,90 --out grazing.png
  btfdome render wood.zarr --view 45,0 --light 30,180 --out img.exr --json
  btfdome render wood.btf --renderer mitsuba --scene sphere --view 45,0 --light 30,180 --size 256x256 --out s.png
  btfdome render wood.btf --renderer mitsuba --scene docs/mitsuba/sphere.xml --out sphere.png

Angles are THETA,PHI in degrees in the sample frame (theta from the normal).
--renderer mitsuba (pip install mitsuba; CPU scalar_rgb) renders a compressed BTF with the btfdome_btf
BSDF plugin under a directional light of irradiance 1: --scene plane (the film mapped onto the sample
texel for texel, as the builtin renderer), sphere or cloth (world z up, camera from --view), or a Mitsuba
scene .xml that uses the plugin (<bsdf type="btfdome_btf"><string name="filename" value="wood.btf"/>
<float name="tiles_per_uv" value="2"/></bsdf>; --view, --light and --size are then the scene's own)."""

RENDERERS = ("builtin", "mitsuba")

log = logging.getLogger(__name__)


def add_arguments(p):
    p.add_argument("source", help="measurement or compressed BTF")
    p.add_argument("--view", type=direction_type, default="0,0", help="view direction THETA,PHI in degrees (0,0)")
    p.add_argument("--light", type=direction_type, default="0,0", help="light direction THETA,PHI in degrees (0,0)")
    p.add_argument("--exposure", type=float, help="PNG only: scale before tone mapping (default: automatic)")
    p.add_argument("--renderer", choices=RENDERERS, default="builtin", help="builtin (flat, default) or mitsuba")
    p.add_argument("--scene", default="plane", help="mitsuba: plane, sphere, cloth or a scene .xml (default plane)")
    p.add_argument(
        "--size", help="mitsuba: image WIDTHxHEIGHT in pixels (default: the BTF's size for the plane, else 256x256)"
    )
    p.add_argument("--spp", type=positive_int, help="mitsuba: samples per pixel (default 1, or the scene file's)")
    p.add_argument("--tiles-per-uv", type=float, default=1.0, help="mitsuba: BTF tiles per UV unit (default 1)")
    add_output(p, "image to write: .png or .exr")


def _size(args, source):
    if args.size is None:
        return (source.width, source.height) if args.scene == "plane" else (256, 256)
    try:
        w, h = (int(x) for x in args.size.lower().split("x"))
    except ValueError:
        raise InputError(f"--size must be WIDTHxHEIGHT, got {args.size!r}") from None
    if not (0 < w <= 8192 and 0 < h <= 8192):
        raise InputError(f"--size must be 1 to 8192 pixels each way, got {args.size}")
    return w, h


def _render_mitsuba(args):
    from synthesis.mitsuba_bsdf import SCENES, render_mitsuba

    if args.scene not in SCENES and not args.scene.lower().endswith(".xml"):
        raise InputError(f"unknown --scene '{args.scene}'; choose one of {', '.join(SCENES)} or give a .xml file")
    if not args.tiles_per_uv > 0:
        raise InputError(f"--tiles-per-uv must be positive, got {args.tiles_per_uv}")
    source = CompressedBTF(args.source)
    w, h = _size(args, source)
    with tempfile.TemporaryDirectory(prefix="btfdome-mitsuba-") as work:
        image = render_mitsuba(
            source.path,
            args.scene,
            args.view,
            args.light,
            width=w,
            height=h,
            spp=args.spp,
            tiles_per_uv=args.tiles_per_uv,
            work_dir=work,
        )
    return image


def _outside_samplings(args):
    """Warnings for a --view or --light further from the normal than the source's own directions (the image
    extrapolates beyond what was measured)."""
    source = open_source(args.source, check_chunks=False)
    warnings = []
    for what, direction, dirs in (("view", args.view, source.view_dirs), ("light", args.light, source.light_dirs)):
        measured = Sampling.from_directions(what, dirs)
        theta = float(to_theta_phi(np.asarray(direction))[0])
        if theta > measured.theta_phi[0].max() + COVER_TOLERANCE_DEG:
            warnings.append(
                f"the {what} at {theta:.1f} degrees lies outside {args.source}'s {what}s (up to "
                f"{measured.theta_phi[0].max():.1f} degrees): the image extrapolates and is not measured data"
            )
    return warnings


def run(args):
    if args.exposure is not None and not args.exposure > 0:
        raise InputError(f"--exposure must be positive, got {args.exposure}")
    if args.exposure is not None and Path(args.out).suffix.lower() == ".exr":
        raise InputError("--exposure belongs to a .png output; an .exr keeps the linear radiance unscaled")
    warnings = _outside_samplings(args)
    if args.renderer == "mitsuba":
        image = _render_mitsuba(args)
    else:
        if args.scene != "plane" or args.size is not None:
            raise InputError(
                "--scene and --size belong to --renderer mitsuba; the builtin renderer draws the flat sample"
            )
        source = open_source(args.source)
        log.info("%s", describe_directions(source, args.view, args.light))
        image = render_flat(source, args.view, args.light)
    if not np.isfinite(image).all():
        raise DataError(
            f"{args.source}: the image at this view and light holds NaN or infinite radiance; fix the source data"
        )
    exposure = save_render(args.out, image, args.exposure, overwrite=args.overwrite)
    for warning in warnings:
        print(f"btfdome render: warning: {warning}", file=sys.stderr)
    h, w = image.shape[:2]
    result = {
        "out": args.out,
        "size": [w, h],
        "renderer": args.renderer,
        "exposure": exposure,
        "mean_radiance": float(image.mean()),
        "warnings": warnings,
    }
    return result, f"wrote {args.out} ({w}x{h}, {args.renderer}, mean radiance {image.mean():.4g})"
