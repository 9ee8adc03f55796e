from pathlib import Path

from pipeline.child import run_in_child
from pipeline.dome_run import dome_stages, stage_names
from pipeline.report import run_figures, run_warnings, write_run_report
from pipeline.run_config import load_run_config
from pipeline.runner import Runner

INTERRUPTED = "the finished stages and the capture's verified shots are kept; run the same command again to go on"
HELP = "run every stage from the dome to a finished BTF from a configuration file, resumably"
EXAMPLES = f"""examples:
  btfdome run wood.toml                      # stages into wood.run/
  btfdome run wood.toml --out /data/runs/wood
  btfdome run wood.toml --force enlarge      # redo enlarge (and what follows)

A real dome session, step by step (docs/run.md has a complete configuration file):
  1. Flat field: put the uniform reference (light panel) on the holder and capture it once:
       btfdome capture --port /dev/ttyUSB0 --drop-dir /data/tether --plan flatfield --sampling dome1 \\
           --session /data/flat-YYYY-MM-DD
  2. Put the sample on the holder (centred on the ChArUco board), write the configuration file
     ([dome] port, drop_dir, sampling; [flatfield] session, radiance; [holder] board; [sample] texels,
     pitch; [constraints] the photos of the whole sample with their nominal view/light pairs, light
     positions and board photos for the outside camera; [synthesis] options).
  3. btfdome run CONFIG.toml: capture (resumable), calibrate the dome cameras from the markers,
     assemble, compress, calibrate the outside camera, rectify the photos, enlarge, evaluate.
  4. Interrupted (Ctrl-C, a crash, a power cut)? Run the same command again: finished stages are kept,
     the capture continues its session, the stage that was running is redone.
  5. Look at RUN/report.html: the result's figures (its estimated error), renders of the sample and the
     result, the constraint photos beside the result at their nominal view and light, the stages' time
     and memory, the calibrations; the figures are printed at the end too.
Stages: {", ".join(stage_names())} (evaluate: with [evaluation] truth)."""


def add_arguments(p):
    p.add_argument("config", help="run configuration (TOML)")
    p.add_argument("--out", help="run folder (default: CONFIG without .toml plus .run, beside it)")
    p.add_argument("--force", metavar="STAGE", help="redo this stage and every stage after it")


def run(args):
    config = load_run_config(args.config)
    folder = Path(args.out) if args.out else Path(args.config).with_suffix(".run")
    runner = Runner(folder, dome_stages(config), config, force=args.force)
    records = runner.run()
    # in a process of its own as the stages: its renders' memory is returned; written after every stage,
    # from their outputs, it changes none of them
    report = run_in_child(write_run_report, folder)[0]
    figures, warnings = run_figures(records), run_warnings(records)
    lines = [f"run {folder}: every stage done", "  stage              seconds  CPU seconds  peak RSS"]
    lines += [
        f"  {name:16s} {r['seconds']:9.1f} {_cpu(r):>12s} {r['peak_rss_mb']:7.0f} MB" for name, r in records.items()
    ]
    lines += [f"  {what}: {text}" for what, text in figures]
    lines += [f"  warning ({stage}): {text}" for stage, text in warnings]
    lines.append(f"report: {report}")
    result = {"folder": str(folder), "stages": records, "report": report, "figures": dict(figures)}
    return {**result, "warnings": [{"stage": s, "warning": w} for s, w in warnings]}, "\n".join(lines)


def _cpu(record):
    """A record's CPU seconds (records of versions before them have none)."""
    return "" if record.get("cpu_seconds") is None else f"{record['cpu_seconds']:.1f}"
