from pathlib import Path

import zarr

from acquisition.folder_import import import_image_folder
from acquisition.measurement import MEASUREMENT_FORMAT
from btfcore.errors import InputError
from pipeline.commands.common import add_output, positive_int, seed
from synthesis.btf import BTF_FORMAT
from synthesis.distributed import connect
from synthesis.ubo2014 import import_ubo2014

HELP = "import a folder of images (as a measurement) or a Bonn UBO2014 .btf file (as a compressed BTF)"
EXAMPLES = """examples:
  btfdome import scans/leather --out leather.zarr
  btfdome import scans/leather --out leather.zarr --texel-pitch-mm 0.1 --json
  btfdome import UBO_LEATHER01.btf --out leather.btf

A folder holds v{view:03d}_l{light:03d}.exr (linear float) or .png (16-bit linear)
and directions.json: {"views": [[x,y,z], ...], "lights": [[x,y,z], ...]}, z = surface normal.

A file is read as UBO2014 DFMF (signature !DFMF08FCR). Log-RGB files (colour
model 12, as `btfdome export --color-model 12` writes) are imported exactly; other colour
models (e.g. 11, the UBO2014 database's) are decoded and re-fitted with
--components components (default: the file's largest per-channel count)."""


def add_arguments(p):
    p.add_argument("source", help="folder of images and directions.json, or a UBO2014 .btf file")
    p.add_argument("--texel-pitch-mm", type=float, help="folder: size of one texel in mm (default 1)")
    p.add_argument("--components", type=positive_int, help="UBO2014 re-fit: number of components k")
    p.add_argument("--seed", type=seed, help="UBO2014 re-fit: seed of the randomized SVD (default 0)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="UBO2014 re-fit: dask.distributed scheduler to run on")
    add_output(p, "measurement store (from a folder) or compressed BTF store (from a .btf file) to write")


#: The stores btfdome writes, by their `format` attribute: already in btfdome's formats, nothing to import.
_OWN_FORMATS = {MEASUREMENT_FORMAT: "measurement", BTF_FORMAT: "compressed BTF"}


#: Options that apply to one kind of source only: (flag, its argparse name).
_FOLDER_OPTIONS = (("--texel-pitch-mm", "texel_pitch_mm"),)
_UBO2014_OPTIONS = (("--components", "components"), ("--seed", "seed"), ("--scheduler", "scheduler"))


def run(args):
    if not Path(args.source).exists():
        raise InputError(f"{args.source}: no such file or folder (a folder of images, or a UBO2014 .btf file)")
    is_file = Path(args.source).is_file()
    misplaced = [
        flag for flag, name in (_FOLDER_OPTIONS if is_file else _UBO2014_OPTIONS) if getattr(args, name) is not None
    ]
    if misplaced:
        source, kind = ("a UBO2014 file", "a folder of images") if is_file else ("a folder", "a UBO2014 file's re-fit")
        verb = "applies" if len(misplaced) == 1 else "apply"
        raise InputError(f"{', '.join(misplaced)} {verb} only to {kind}; {args.source} is {source}: leave it out")
    if is_file:
        return _run_ubo2014(args)
    if what := _OWN_FORMATS.get(_store_format(args.source)):
        raise InputError(
            f"{args.source} is already a btfdome {what}; import is not needed: give it to the other commands "
            f"as it is (btfdome info {args.source})"
        )
    nv, nl, h, w = import_image_folder(
        args.source,
        args.out,
        texel_pitch_mm=1.0 if args.texel_pitch_mm is None else args.texel_pitch_mm,
        overwrite=args.overwrite,
    )
    result = {"out": args.out, "views": nv, "lights": nl, "size": [w, h]}
    return result, f"wrote {args.out}: {w}x{h} texels, {nv} views x {nl} lights"


def _run_ubo2014(args):
    options = dict(components=args.components, overwrite=args.overwrite)
    if args.scheduler:
        with connect(args.scheduler) as client:
            stats = import_ubo2014(
                args.source,
                args.out,
                compress_options={"seed": 0 if args.seed is None else args.seed, "client": client},
                **options,
            )
    else:
        stats = import_ubo2014(
            args.source, args.out, compress_options={"seed": 0 if args.seed is None else args.seed}, **options
        )
    w, h = stats["size"]
    result = {"out": args.out, "format": "ubo2014", **stats}
    return result, (
        f"wrote {args.out}: {w}x{h} texels, {stats['views']} views x {stats['lights']} lights, "
        f"k = {stats['components']} ({stats['mode']}, colour model {stats['color_model']} "
        f"{stats['color_model_name']})"
    )


def _store_format(path):
    """The `format` attribute of the zarr group at `path`, or None (no group there)."""
    if not (Path(path) / "zarr.json").is_file():
        return None
    try:
        return zarr.open_group(str(path), mode="r").attrs.get("format")
    except Exception:  # a damaged store: the folder import says what is missing
        return None
