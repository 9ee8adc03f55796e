"""Argument types shared by the subcommands; each turns bad text into a one-line error."""

import argparse

from acquisition.measurement import Region
from btfcore.directions import parse_theta_phi, parse_view_light
from btfcore.errors import InputError

__all__ = [
    "size_type",
    "region_type",
    "position_type",
    "direction_type",
    "view_light_type",
    "positive_int",
    "add_output",
    "add_verbose",
]


def size_type(text):
    """'WxH' -> (H, W)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not WIDTHxHEIGHT in texels (e.g. 512x512)") from None
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"size '{text}' must be positive")
    return h, w


def position_type(text):
    """'X,Y' in texels -> (x, y)."""
    try:
        x, y = (int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not X,Y in texels (e.g. 128,128)") from None
    return x, y


def direction_type(text):
    """'THETA,PHI' in degrees -> unit vector (3,)."""
    try:
        return parse_theta_phi(text)
    except InputError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def view_light_type(text):
    """'THETA,PHI/THETA,PHI' (view/light, degrees) -> (view (3,), light (3,))."""
    try:
        return parse_view_light(text)
    except InputError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def region_type(text):
    try:
        return Region.parse(text)
    except Exception as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def positive_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a whole number") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{value} must be positive")
    return value


def seed(text):
    """argparse type of a random seed: a whole number >= 0 (numpy's generators refuse negative seeds)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"seed '{text}' is not a whole number") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"seed {value} must be 0 or more")
    return value


def add_output(parser, help_text):
    parser.add_argument("--out", required=True, help=help_text)
    parser.add_argument("--overwrite", action="store_true", help="replace an existing output (only once complete)")


def add_verbose(parser, default=argparse.SUPPRESS):
    """-v/--verbose (counted) on `parser`; sub-parsers leave the main parser's count alone by default."""
    parser.add_argument(
        "-v",
        "--verbose",
        action="count",
        default=default,
        help="diagnostics on stderr: -v what each stage decides, -vv everything (debug)",
    )
