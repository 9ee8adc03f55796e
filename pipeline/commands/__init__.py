"""Subcommands of `btfdome`: each module has HELP, EXAMPLES, add_arguments(parser), run(args)."""

from pipeline.commands import capture, compress, constraints, demo, enlarge, evaluate, info, material, render
from pipeline.commands import assemble, reconstruct, run, simulate
from pipeline.commands import calibrate
from pipeline.commands import import_ as import_cmd
from pipeline.commands import export
from pipeline.commands import rectify

#: Subcommand name -> module, in the order `btfdome --help` lists them.
COMMANDS = {
    "material": material,
    "import": import_cmd,
    "compress": compress,
    "constraints": constraints,
    "enlarge": enlarge,
    "evaluate": evaluate,
    "render": render,
    "reconstruct": reconstruct,
    "simulate": simulate,
    "capture": capture,
    "assemble": assemble,
    "calibrate": calibrate,
    "rectify": rectify,
    "info": info,
    "run": run,
    "demo": demo,
    "export": export,
}
