from acquisition.folder_import import import_image_folder
from pipeline.commands.common import add_output

HELP = "import a folder of images v000_l000.exr|png with directions.json as a measurement"
EXAMPLES = """examples:
  btfdome import scans/leather --out leather.zarr
  btfdome import scans/leather --out leather.zarr --texel-pitch-mm 0.1 --json

The folder holds v{view:03d}_l{light:03d}.exr (linear float) or .png (16-bit linear)
and directions.json: {"views": [[x,y,z], ...], "lights": [[x,y,z], ...]}, z = surface normal."""


def add_arguments(p):
    p.add_argument("folder", help="folder of images and directions.json")
    p.add_argument("--texel-pitch-mm", type=float, default=1.0, help="size of one texel in mm (default 1)")
    add_output(p, "measurement store to write (zarr folder)")


def run(args):
    nv, nl, h, w = import_image_folder(args.folder, args.out, texel_pitch_mm=args.texel_pitch_mm,
                                       overwrite=args.overwrite)
    result = {"out": args.out, "views": nv, "lights": nl, "size": [w, h]}
    return result, f"wrote {args.out}: {w}x{h} texels, {nv} views x {nl} lights"
