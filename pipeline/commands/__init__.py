"""Subcommands of `btfdome`: each module has HELP, EXAMPLES, add_arguments(parser), run(args).

`command(name)` imports a subcommand's module when it is first needed, so that a `btfdome` process imports
the libraries of the command it runs and not those of all the others (together about a second of CPU more
for every command a script or a test runs).
"""

import importlib

__all__ = ["COMMANDS", "command"]

#: Subcommand name -> its module in this package, in the order `btfdome --help` lists them.
COMMANDS = {
    "material": "material",
    "import": "import_",
    "compress": "compress",
    "constraints": "constraints",
    "enlarge": "enlarge",
    "evaluate": "evaluate",
    "render": "render",
    "reconstruct": "reconstruct",
    "simulate": "simulate",
    "photograph": "photograph",
    "capture": "capture",
    "assemble": "assemble",
    "calibrate": "calibrate",
    "rectify": "rectify",
    "info": "info",
    "run": "run",
    "demo": "demo",
    "export": "export",
    "view": "view",
}


def command(name):
    """The module of subcommand `name` (a key of `COMMANDS`)."""
    return importlib.import_module(f"{__name__}.{COMMANDS[name]}")
