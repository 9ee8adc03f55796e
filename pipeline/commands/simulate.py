import signal
import sys
import tempfile
import threading
from pathlib import Path

from btfcore.directions import sampling, sampling_names
from btfcore.errors import InputError
from pipeline.commands.common import seed, size_type
from simulators.dome import DomeFaults, RecordedShots, RenderedShots, SimulatedDome
from simulators.materials import FAMILIES, render_measurement
from simulators.native import FIRMWARE_KINDS, missing_build

HELP = "run the simulated dome on a pseudo-terminal until stopped (Ctrl-C)"
EXAMPLES = """examples:
  btfdome simulate --link /tmp/dome --drop-dir drop
  btfdome simulate --link /tmp/dome --drop-dir drop --measurement wood.zarr --faults garble=0.05,miss=0.02,reset=80
  btfdome simulate --link /tmp/dome --drop-dir drop --recorded sessions/wood-s1
  btfdome simulate --link /tmp/dome --drop-dir drop --firmware avr   (the ATmega2560 build in simavr; make firmware)

Then, in another shell:  btfdome capture --port /tmp/dome --drop-dir drop --plan measurement --sampling dome1-13 ...
Faults: garble=P (frames garbled), drop=P (device frames lost), miss=P (camera ignores a trigger),
reset=N (reboot at the N-th EXPOSE), truncate=N+M (those files cut short), dead=C+D (cameras that never
write), seed=S. The first line printed is the port path."""


def add_arguments(p):
    p.add_argument("--link", required=True, help="path of a symlink to create that points at the pseudo-terminal")
    p.add_argument("--drop-dir", required=True, help="hot folder root: camera i writes into DROP/camNNN/")
    source = p.add_mutually_exclusive_group()
    source.add_argument("--measurement", help="measurement (zarr) to photograph; views and lights one sampling")
    source.add_argument("--recorded", help="capture session whose RAW files are served when a shot is fired")
    p.add_argument(
        "--family",
        default="wood",
        choices=FAMILIES,
        help="without --measurement/--recorded: material to render first (default wood)",
    )
    p.add_argument(
        "--sampling",
        default="dome1-13",
        choices=sampling_names(),
        help="without --measurement/--recorded: the dome's layout (default dome1-13)",
    )
    p.add_argument(
        "--texels",
        type=size_type,
        default=(64, 64),
        metavar="WxH",
        help="without --measurement/--recorded: sample size in texels (default 64x64)",
    )
    p.add_argument(
        "--camera-size",
        type=size_type,
        default=(240, 320),
        metavar="WxH",
        help="simulated camera resolution (default 320x240)",
    )
    p.add_argument(
        "--flat-radiance",
        type=float,
        help="photograph a uniform reference of this radiance instead of the sample (flat field)",
    )
    p.add_argument(
        "--firmware",
        default="python",
        choices=FIRMWARE_KINDS,
        help="the controller behind the port: the Python simulation (default), the C firmware's host build, "
        "or its ATmega2560 build in simavr (host and avr: build them with make firmware)",
    )
    p.add_argument("--faults", default="", help="fault injection, e.g. garble=0.05,miss=0.02,reset=80")
    p.add_argument("--seed", type=seed, default=1, help="material seed (default 1)")


def _serve(dome):
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        while not stop.wait(0.2):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)


def run(args):
    faults = DomeFaults.parse(args.faults)
    if args.recorded and args.flat_radiance is not None:
        raise InputError("--flat-radiance photographs a rendered reference; it cannot be used with --recorded")
    if Path(args.link).exists() or Path(args.link).is_symlink():
        raise InputError(f"{args.link} already exists; choose another --link or remove it")
    if args.firmware != "python" and missing_build(args.firmware):
        raise InputError(missing_build(args.firmware))
    with tempfile.TemporaryDirectory(prefix="btfdome-simulate-") as scratch:
        if args.recorded:
            source = RecordedShots(args.recorded)
        else:
            measurement = args.measurement
            if measurement is None:
                dirs = sampling(args.sampling).directions
                measurement = Path(scratch) / f"{args.family}.zarr"
                render_measurement(args.family, args.texels, dirs, dirs, measurement, seed=args.seed)
            height, width = args.camera_size
            source = RenderedShots(measurement, camera_size=(width, height), flat_radiance=args.flat_radiance)
        dome = SimulatedDome(source, Path(args.drop_dir), faults, link_path=args.link, firmware_kind=args.firmware)
        with dome:
            print(dome.port, flush=True)
            print(
                f"simulated dome ({args.firmware} firmware) on {dome.link.port} (link {args.link}): layout "
                f"{source.layout}, drop folder {args.drop_dir}; Ctrl-C to stop",
                file=sys.stderr,
                flush=True,
            )
            n = len(sampling(source.layout))
            print(
                f"  cameras cam000 .. cam{n - 1:03d}, lights 0 .. {n - 1} at the {source.layout} directions",
                file=sys.stderr,
            )
            holder = getattr(source, "holder", None)
            if holder is not None:
                print(
                    f"  holder board: --squares {holder.squares[0]}x{holder.squares[1]} --square-mm "
                    f"{holder.square_mm:g} --marker-mm {holder.marker_mm:g} --dictionary {holder.dictionary}",
                    file=sys.stderr,
                    flush=True,
                )
            _serve(dome)
            stats = dome.stats()
    summary = (
        f"simulated dome stopped: {stats['exposes']} EXPOSE commands, {stats['files_written']} files written, "
        f"{stats['triggers_missed']} triggers missed, {stats['frames_garbled']} frames garbled"
    )
    if "light_errors" in stats:
        summary += (
            f"; firmware pins: {stats['fired']} shutter openings, {stats['light_errors']} with another light than "
            f"commanded, {stats['timing_errors']} held longer or shorter than commanded"
        )
    return {"port": args.link, **stats}, summary
