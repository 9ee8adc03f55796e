"""Subcommands of `btfdome`: each module has HELP, EXAMPLES, add_arguments(parser), run(args)."""

from pipeline.commands import (
    assemble,
    calibrate,
    capture,
    compress,
    constraints,
    demo,
    enlarge,
    evaluate,
    export,
    info,
    material,
    photograph,
    reconstruct,
    rectify,
    render,
    run,
    simulate,
    view,
)
from pipeline.commands import import_ as import_cmd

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
    "photograph": photograph,
    "capture": capture,
    "assemble": assemble,
    "calibrate": calibrate,
    "rectify": rectify,
    "info": info,
    "run": run,
    "demo": demo,
    "export": export,
    "view": view,
}
