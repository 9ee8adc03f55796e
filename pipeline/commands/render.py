import numpy as np

from btfcore.errors import DataError, InputError
from pipeline.commands.common import add_output, direction_type
from synthesis.btf import open_source
from synthesis.render import render_flat, save_render

HELP = "render a measurement or compressed BTF as a flat sample (PNG tone-mapped, EXR linear)"
EXAMPLES = """examples:
  btfdome render wood.btf --view 0,0 --light 75,90 --out grazing.png
  btfdome render wood.zarr --view 45,0 --light 30,180 --out img.exr --json

Angles are THETA,PHI in degrees in the sample frame (theta from the normal)."""


def add_arguments(p):
    p.add_argument("source", help="measurement or compressed BTF")
    p.add_argument("--view", required=True, type=direction_type, help="view direction THETA,PHI in degrees")
    p.add_argument("--light", required=True, type=direction_type, help="light direction THETA,PHI in degrees")
    p.add_argument("--exposure", type=float, help="PNG only: scale before tone mapping (default: automatic)")
    add_output(p, "image to write: .png or .exr")


def run(args):
    if args.exposure is not None and not args.exposure > 0:
        raise InputError(f"--exposure must be positive, got {args.exposure}")
    source = open_source(args.source)
    image = render_flat(source, args.view, args.light)
    if not np.isfinite(image).all():
        raise DataError(
            f"{args.source}: the image at this view and light holds NaN or infinite radiance; fix the source data"
        )
    exposure = save_render(args.out, image, args.exposure, overwrite=args.overwrite)
    result = {
        "out": args.out,
        "size": [source.width, source.height],
        "exposure": exposure,
        "mean_radiance": float(image.mean()),
    }
    return result, f"wrote {args.out} ({source.width}x{source.height}, mean radiance {image.mean():.4g})"
