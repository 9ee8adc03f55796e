from synthesis.btf import CompressedBTF, open_source

HELP = "describe a measurement or compressed BTF"
EXAMPLES = """examples:
  btfdome info wood.zarr
  btfdome info wood.btf --json"""


def add_arguments(p):
    p.add_argument("path", help="measurement or compressed BTF")


def run(args):
    s = open_source(args.path, check_chunks=False)  # metadata only: no need to walk every chunk
    kind = "compressed BTF" if isinstance(s, CompressedBTF) else "measurement"
    result = {
        "path": args.path,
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
    return (
        result,
        f"{args.path}: {kind}, {s.width}x{s.height} texels, "
        f"{len(s.view_dirs)} views x {len(s.light_dirs)} lights{extra}",
    )
