from acquisition.cameras import DEFAULT_FILE_TIMEOUT_S
from acquisition.capture import DEFAULT_MAX_ATTEMPTS
from acquisition.capture_stage import CaptureParams, capture
from acquisition.controller import DEFAULT_RETRIES, DEFAULT_TIMEOUT_S
from acquisition.plan import DEFAULT_EXPOSURE_US, PLAN_KINDS
from calibration.light_files import read_light_file
from pipeline.commands.common import direction_type, positive_int, view_light_type

INTERRUPTED = "the session keeps every verified shot; run the same command with --resume to go on"
HELP = "run a capture plan on the dome into a crash-safe, resumable session folder"
EXAMPLES = """examples:
  btfdome capture --port /dev/ttyUSB0 --drop-dir /data/tether --plan measurement --sampling dome1 --session wood-s1
  btfdome capture --port /dev/ttyUSB0 --drop-dir /data/tether --plan measurement --sampling dome1 \\
      --session wood-s1 --resume
  btfdome capture --port /tmp/dome --drop-dir drop --plan constraints --pairs 0,0/0,0 30,90/60,180 --session c1
  btfdome capture --port /tmp/dome --drop-dir drop --plan constraints --mean-view 0,0 --brackets 3 --session mean1
  btfdome capture --port /dev/ttyUSB0 --drop-dir /data/tether --plan flatfield --sampling dome1 --session flat1
  btfdome capture --port /dev/ttyUSB0 --drop-dir /data/tether --plan measurement --sampling dome1 \
      --lights-from our-dome.lp --session wood-s2

--plan flatfield: every camera once, with a uniform reference (light panel) in place of the sample.

Each camera's tethering software drops its files into DROP/camNNN/ (NNN = the dome's camera index).
A shot is journalled (fsync'd) once its file is complete, decodes, and lies in SESSION/raw/.
After a crash or Ctrl-C, the same command with --resume re-verifies every journalled file and
takes only the missing or corrupt shots."""


def add_arguments(p):
    p.add_argument("--port", required=True, help="serial port URL: /dev/ttyUSB0, a pseudo-terminal, rfc2217://...")
    p.add_argument("--drop-dir", required=True, help="hot folder root where the cameras' files arrive")
    p.add_argument("--plan", required=True, choices=PLAN_KINDS, help="what to capture")
    p.add_argument(
        "--sampling",
        default="dome1",
        help="measurement and flatfield plans: named sampling of views and lights (default dome1)",
    )
    p.add_argument(
        "--pairs",
        nargs="+",
        type=view_light_type,
        default=[],
        metavar="VIEW/LIGHT",
        help="constraint plan: view/light pairs, each THETA,PHI/THETA,PHI",
    )
    p.add_argument(
        "--mean-view",
        type=direction_type,
        action="append",
        default=[],
        metavar="THETA,PHI",
        help="constraint plan: every light at this view (for a mean-colour image); repeatable",
    )
    p.add_argument("--brackets", type=positive_int, default=1, help="exposures per shot, 2 stops apart (default 1)")
    p.add_argument(
        "--exposure-us",
        type=positive_int,
        default=DEFAULT_EXPOSURE_US,
        help=f"middle exposure in microseconds (default {DEFAULT_EXPOSURE_US})",
    )
    p.add_argument(
        "--lights-from",
        metavar="FILE",
        help="the dome's light directions from a Relight .lp or .dome file (light i = dome light i), "
        "instead of its layout's",
    )
    p.add_argument("--session", required=True, help="session folder to create (or continue with --resume)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted session of the same plan")
    p.add_argument(
        "--file-timeout",
        type=float,
        default=DEFAULT_FILE_TIMEOUT_S,
        help=f"seconds a camera may take to deliver a file (default {DEFAULT_FILE_TIMEOUT_S:g})",
    )
    p.add_argument(
        "--command-timeout",
        type=float,
        default=DEFAULT_TIMEOUT_S,
        help=f"seconds to wait for a reply to a command (default {DEFAULT_TIMEOUT_S:g})",
    )
    p.add_argument(
        "--retries",
        type=int,
        default=DEFAULT_RETRIES,
        help=f"retries of an unanswered command (default {DEFAULT_RETRIES})",
    )
    p.add_argument(
        "--max-attempts",
        type=positive_int,
        default=DEFAULT_MAX_ATTEMPTS,
        help="passes over the plan, each shooting what is still missing, before giving up "
        f"(default {DEFAULT_MAX_ATTEMPTS})",
    )


def params_from_args(args):
    """The `CaptureParams` of the command line (checked by the object itself)."""
    return CaptureParams(
        plan=args.plan,
        sampling=args.sampling,
        pairs=tuple(args.pairs),
        mean_views=tuple(args.mean_view),
        brackets=args.brackets,
        exposure_us=args.exposure_us,
        file_timeout_s=args.file_timeout,
        command_timeout_s=args.command_timeout,
        retries=args.retries,
        max_attempts=args.max_attempts,
        light_dirs=None if args.lights_from is None else read_light_file(args.lights_from).unit_directions(),
        lights_source=args.lights_from,
    )


def run(args):
    result, plan = capture(params_from_args(args), args.port, args.drop_dir, args.session, resume=args.resume)
    summary = (
        f"{args.session}: {plan.describe()}\n"
        f"  {result['shots']} shots taken now, {result['skipped']} already done; {result['reshoots']} reshoots, "
        f"{result['retries']} command retries, {result['resets']} device resets, "
        f"{result['rejected_files']} files set aside in rejected/, {result['late_files']} late files in late/; "
        f"{result['seconds']:.1f} s"
    )
    return result, summary
