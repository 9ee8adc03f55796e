import argparse
import contextlib
import sys

from btfcore.errors import InputError
from btfcore.storage import check_output_path
from pipeline.commands.common import add_output, position_type, positive_int, seed, size_type
from synthesis.btf import CompressedBTF
from synthesis.constraints import read_constraint_set, windowed_constraint_set
from synthesis.correction import describe_correction
from synthesis.enlarge import (
    AUTO,
    AUTO_TILE_TEXELS,
    BACKENDS,
    DEFAULT_HOLDOUT,
    DEFAULT_MAX_ROUNDS,
    DEFAULT_REFINE_PATCHES,
    DEFAULT_TILE_SIZE,
    DEFAULT_TOLERANCE,
    FINAL_VOTES,
    HALO_PATCHES,
    MAX_HOLDOUT,
    PRIORS,
    SCHEDULERS,
    STAGES,
    EnlargeParams,
    enlarge,
)

HELP = "synthesize the BTF of the whole sample from a compressed sample and a constraint set"
EXAMPLES = """examples:
  btfdome enlarge sample.btf random10/ --size 512x512 --sample-at 128,128 --out result.btf
  btfdome enlarge sample.btf top/ --size 256x256 --sample-at 64,64 --out result.btf --seed 2 --json
  btfdome enlarge sample.btf big/ --size 4096x4096 --out result.btf --tile 512 --scheduler threads

--sample-at X,Y is the column and row of the sample's top-left texel in the output; a constraint set from
btfdome rectify records where the sample lay, which is the default (another position is refused). The blend's weights
are estimated from the inputs ('auto', docs/method.md) on the sample's border held out (--holdout), which
also gives the self-estimate of the result's error (estimated_abrdf_rmse)."""


def add_arguments(p):
    p.add_argument("sample", help="compressed BTF of the measured sample")
    p.add_argument("constraints", help="constraint-set folder on the output's texel grid")
    p.add_argument("--size", required=True, type=size_type, help="output WIDTHxHEIGHT in texels")
    p.add_argument(
        "--sample-at",
        type=position_type,
        help="X,Y of the sample in the output (default: where btfdome rectify placed it, from the constraint set)",
    )
    p.add_argument(
        "--stages",
        choices=STAGES,
        default="full",
        help="to (Texture Optimization), to+ps (then Statistical Synthesis once) or full (default: "
        "then the correction learned on the held-out border (linear, nearest-neighbour or a weighted sum "
        "of both) and rounds of Statistical Synthesis and constrained blend, each where the border gains)",
    )
    p.add_argument("--backend", choices=BACKENDS, default="auto", help="compute backend (default auto)")
    p.add_argument("--lambda", dest="lambda_", type=float, default=20000.0, help="control weight (default 20000)")
    p.add_argument("--patch", type=positive_int, default=8, help="neighbourhood size in texels (default 8)")
    p.add_argument(
        "--refine-patches",
        type=_patch_list,
        default=DEFAULT_REFINE_PATCHES,
        help="after the levels, passes at full resolution with these smaller neighbourhoods "
        f"(default {','.join(map(str, DEFAULT_REFINE_PATCHES))}; 'none': the paper's 8x8 only)",
    )
    p.add_argument("--seed", type=seed, default=0, help="random seed (default 0)")
    p.add_argument(
        "--final-vote",
        choices=FINAL_VOTES,
        default="mean",
        help="last TO M-step: mean of the votes (default) or the single best vote (sharper; "
        "better with many constraints)",
    )
    p.add_argument(
        "--tolerance",
        type=float,
        default=DEFAULT_TOLERANCE,
        help=f"stop the rounds when the relative change is below this (default {DEFAULT_TOLERANCE})",
    )
    p.add_argument(
        "--max-rounds",
        type=positive_int,
        default=DEFAULT_MAX_ROUNDS,
        help=f"at most this many rounds (default {DEFAULT_MAX_ROUNDS})",
    )
    p.add_argument(
        "--alpha",
        type=_auto_or_number,
        default=AUTO,
        help="the blend's weight of the result before Statistical Synthesis (Eq. 4; default auto: the "
        "mix of before and after with the least error on the held-out border)",
    )
    p.add_argument(
        "--beta",
        type=_auto_or_number,
        default=AUTO,
        help="the blend's weight of the result after it (default auto, with --alpha; 0: no Statistical "
        "Synthesis in the result)",
    )
    p.add_argument(
        "--blend-noise",
        type=_auto_or_number,
        default=AUTO,
        help="treat the photographs as noisy with this standard deviation in log radiance: soft "
        "constraints (default auto: per constraint row, the RMS of the sample's own residual there; "
        "0: met exactly, the paper's blend)",
    )
    p.add_argument(
        "--blend-prior",
        choices=PRIORS,
        default="held-out",
        help="the blend's metric around the mix of before and after: its error covariance measured on "
        "the held-out border (default) or the sample's eigen-texture variances",
    )
    p.add_argument(
        "--holdout",
        type=float,
        default=DEFAULT_HOLDOUT,
        help="width of the sample's border, as a fraction of its shorter side, synthesized from the "
        f"inside for the weights and the self-estimate (default {DEFAULT_HOLDOUT:g}, at most "
        f"{MAX_HOLDOUT:g}; 0: none, then give --alpha, --beta and --blend-prior sample)",
    )
    p.add_argument(
        "--blend-rcond",
        type=float,
        default=0.0,
        help="truncate the blend's pseudo-inverse below this relative eigenvalue of A A^T "
        "(default 0: constraints met exactly; see docs/method.md for noisy photographs)",
    )
    p.add_argument(
        "--tile",
        type=_tile,
        default=AUTO,
        help=f"synthesize in tiles of this many texels square, each pinned to its finished neighbours, with "
        f"memory bounded whatever the output size (default auto: tiles of {DEFAULT_TILE_SIZE} above "
        f"{AUTO_TILE_TEXELS} output texels; 0: the whole output in memory; in tiles the constraint images are "
        "copied into a scratch store beside --out, removed at the end; docs/method.md)",
    )
    p.add_argument(
        "--halo",
        type=_halo,
        default=AUTO,
        help="texels of the finished neighbours above and left of a tile kept in its synthesis, at least "
        f"--patch (default auto: {HALO_PATCHES} x --patch, the patch at the coarsest level 1/4)",
    )
    p.add_argument(
        "--scheduler",
        choices=SCHEDULERS,
        default=None,
        help="run the tiles as dask tasks on this local scheduler (threads: two tiles at once where their "
        "neighbours are done); default: one after the other",
    )
    add_output(p, "compressed BTF to write (zarr folder)")


def _patch_list(text):
    if text.strip().lower() == "none":
        return ()
    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected sizes like 4,2 or 'none', got '{text}'") from None


def _tile(text):
    if text.strip().lower() == AUTO:
        return AUTO
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of texels, 0 or 'auto', got '{text}'") from None


def _halo(text):
    if text.strip().lower() == AUTO:
        return AUTO
    return positive_int(text)


def _auto_or_number(text):
    if text.strip().lower() == AUTO:
        return AUTO
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or 'auto', got '{text}'") from None


def _sample_at(args, cset):
    """--sample-at, or the position the constraints were rectified with; a different one is refused."""
    recorded = cset.provenance.get("sample_at")
    recorded = tuple(int(v) for v in recorded) if recorded is not None else None
    if args.sample_at is None:
        if recorded is None:
            raise InputError(f"{args.constraints} records no sample position; give --sample-at X,Y")
        return recorded
    if recorded is not None and tuple(args.sample_at) != recorded:
        raise InputError(
            f"--sample-at {args.sample_at[0]},{args.sample_at[1]} differs from {recorded[0]},{recorded[1]}, where "
            f"{args.constraints} was rectified with the sample; leave --sample-at out, or rectify again"
        )
    return tuple(args.sample_at)


def params_from(args):
    """The `EnlargeParams` of parsed arguments (checked: `InputError` on a bad combination)."""
    return EnlargeParams(
        stages=args.stages,
        lambda_=args.lambda_,
        patch=args.patch,
        refine_patches=args.refine_patches,
        seed=args.seed,
        backend=args.backend,
        tolerance=args.tolerance,
        max_rounds=args.max_rounds,
        alpha=args.alpha,
        beta=args.beta,
        blend_rcond=args.blend_rcond,
        blend_noise=args.blend_noise,
        blend_prior=args.blend_prior,
        holdout=args.holdout,
        final_vote=args.final_vote,
        tile=args.tile,
        halo=args.halo,
    )


def _no_round(result):
    """Whether a `full` run kept no round of Statistical Synthesis and blend."""
    return result["stages"] == "full" and not result["round_changes"]


def run(args):
    params = params_from(args)
    check_output_path(args.out, args.overwrite)  # before the tiles' scratch copy of the photographs
    with contextlib.ExitStack() as stack:
        if params.tile_for(args.size):
            # in tiles: the constraint images in a chunked scratch store, each tile reads its window
            cset = stack.enter_context(windowed_constraint_set(args.constraints, args.out))
        else:
            cset = read_constraint_set(args.constraints)
        r = enlarge(
            CompressedBTF(args.sample),
            cset,
            args.out,
            size=args.size,
            sample_at=_sample_at(args, cset),
            params=params,
            overwrite=args.overwrite,
            scheduler=args.scheduler,
        )
    for warning in r["warnings"]:
        print(f"btfdome enlarge: warning: {warning}", file=sys.stderr)
    for note in r["notes"]:
        print(f"btfdome enlarge: note: {note}", file=sys.stderr)
    h, w = args.size
    estimate = r["estimated_abrdf_rmse"]
    stages = r["stages"]
    corrected = f" with the border's {describe_correction(r['correction'])}" if r["correction"] else ""
    if _no_round(r):
        stages += "; no blend round kept: Texture Optimization's result" + corrected
    elif r["stages"] == "full" and r["correction"]:
        stages += ";" + corrected
    return (
        r,
        f"wrote {args.out}: {w}x{h} texels ({stages}) in {r['seconds']:.1f} s, peak {r['peak_rss_mb']:.0f} MB"
        + (
            ""
            if estimate is None
            else f"; estimated ABRDF RMSE {estimate:.4g} (from the held-out border of the sample, docs/method.md)"
        ),
    )
