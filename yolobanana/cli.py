"""The ``yolobanana`` command line: a thin dispatcher over ``yolobanana.commands``.

Each subcommand lives in its own module ``yolobanana/commands/<name>.py`` that defines

- ``HELP``: one line for ``yolobanana --help``;
- ``add_arguments(parser)``: its flags (no heavy imports at module level);
- ``run(args) -> int``: the work, returning the exit code.

Results go to stdout, logs and progress to stderr. Bad input raises
:class:`yolobanana.errors.InputError`, printed here as one line with exit code 2; a missing
optional dependency prints the extra to install and exits 3.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

from . import __version__
from .errors import InputError, MissingExtraError

# Subcommand name -> module under yolobanana.commands (kebab-case names, snake_case modules).
COMMANDS = (
    "demo",
    "run",
    "measure",
    "fit-weight",
    "synth",
    "train",
    "train-refiner",
    "merge-refiners",
    "eval",
    "export",
    "quantize",
    "models",
    "stem",
    "sucker",
    "bench",
)


def _command_module(name: str):
    modname = f"yolobanana.commands.{name.replace('-', '_')}"
    if importlib.util.find_spec(modname) is None:
        return None
    return importlib.import_module(modname)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="yolobanana",
        description="Banana-orchard perception: stalk XYZ and bunch weight from RGB-D frames, "
        "pseudo-stem phenotypes from range scans, sucker morphology from point clouds.",
    )
    parser.add_argument("--version", action="version", version=f"yolobanana {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        module = _command_module(name)
        if module is None:
            continue
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args._argv = list(sys.argv[1:] if argv is None else argv)  # the command line, for reports that name it
    if getattr(args, "_run", None) is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args._run(args) or 0)
    except InputError as exc:
        print(f"yolobanana {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except MissingExtraError as exc:
        print(f"yolobanana {args.command}: error: {exc}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print(f"yolobanana {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except OSError as exc:  # a folder that cannot be written, a full disk: the system's one line, no traceback
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"yolobanana {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
