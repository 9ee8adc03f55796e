from btfcore.errors import InputError
from pipeline.commands.common import add_output, positive_int, seed
from synthesis.btf import CompressedBTF
from synthesis.ubo2014 import COLOR_MODELS, DEFAULT_EXPORT_MODEL, DTYPES, EXPORT_MODELS, LOG_RGB, export_ubo2014

HELP = "export a compressed BTF to another format (Bonn UBO2014 DFMF)"
EXAMPLES = """examples:
  btfdome export wood.btf --format ubo2014 --out WOOD.btf
  btfdome export wood.btf --format ubo2014 --components 32 --out WOOD.btf --json
  btfdome export wood.btf --format ubo2014 --color-model 12 --dtype single --out WOOD-exact.btf

By default the UBO2014 file uses colour model 11 (log luminance and chroma
ratios, as the Bonn database's files), which every public reader decodes:
each channel is re-fitted with --components components (default: the BTF's
k), and the error of the re-fit (relative RMS against the BTF, overall and
for the worst image) is printed and stored in the file's XML. Readers built
on btf.hh clip RGB to [0, 1]: a BTF brighter than 1 is reported. Colour
model 0 (linear RGB) needs more components for the same error. Colour model
12 (log RGB) writes our factors exactly, up to --dtype, but only btflib and
`btfdome import` decode it; readers that assume eps = 1e-5 see the radiance
plus (eps - 1e-5)."""

FORMATS = ("ubo2014",)


def add_arguments(p):
    p.add_argument("btf", help="compressed BTF store (zarr folder)")
    p.add_argument("--format", choices=FORMATS, default="ubo2014", help="file format to write (default ubo2014)")
    p.add_argument(
        "--color-model",
        type=int,
        choices=EXPORT_MODELS,
        default=DEFAULT_EXPORT_MODEL,
        help="DFMF colour model: 11 (default, as the Bonn database), 0 (linear RGB), 12 (log RGB, exact)",
    )
    p.add_argument("--components", type=positive_int, help="re-fit (models 11, 0): components per channel")
    p.add_argument("--seed", type=seed, help="re-fit (models 11, 0): seed of the randomized SVD (default 0)")
    p.add_argument(
        "--dtype",
        choices=tuple(DTYPES),
        default="half",
        help="float precision of the factors: half (as the Bonn database) or single",
    )
    add_output(p, "file to write")


def run(args):
    if args.color_model == LOG_RGB and args.seed is not None:
        raise InputError(
            "--seed applies only to a re-fit (colour models 11 and 0); model 12 writes the BTF's factors as they are"
        )
    stats = export_ubo2014(
        CompressedBTF(args.btf),
        args.out,
        color_model=args.color_model,
        components=args.components,
        dtype=args.dtype,
        seed=0 if args.seed is None else args.seed,
        overwrite=args.overwrite,
    )
    result = {"out": args.out, "format": args.format, **stats}
    model = f"colour model {stats['color_model']} ({COLOR_MODELS[stats['color_model']]})"
    text = (
        f"wrote {args.out}: UBO2014 DFMF, {model}, k = {stats['components']}, "
        f"{stats['dtype']} floats, {stats['bytes'] / 1e6:.1f} MB"
    )
    if stats["color_model"] != LOG_RGB:
        text += (
            f"\nre-fit error: {100 * stats['refit_rms']:.3f}% relative RMS "
            f"(worst image {100 * stats['refit_worst_image_rms']:.3f}%), stored in the file"
        )
        if stats["max_value"] > 1.0:
            text += (
                f"\nnote: radiance reaches {stats['max_value']:.3g}; readers built on btf.hh clip RGB to [0, 1]"
                " (scale the BTF, or export with --color-model 0)"
            )
    return result, text
