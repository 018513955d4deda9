"""`uwlab` command line: one sub-command per module, thin over the library.

Exit codes: 0 ok, 1 runtime failure, 2 usage or input error. Errors are one line on
stderr, never a traceback (set UWLAB_DEBUG=1 to see it).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from uwlab import __version__
from uwlab.errors import UwlabError

#: sub-command name -> module with ``add_parser(subparsers)`` and ``run(args) -> int``
COMMANDS: dict[str, str] = {
    "simulate": "uwlab.cli.simulate",
    "restore": "uwlab.cli.restore",
    "capture": "uwlab.cli.capture",
    "calibrate": "uwlab.cli.calibrate",
    "visibility": "uwlab.cli.visibility",
    "lights": "uwlab.cli.lights",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="uwlab", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"uwlab {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module_name in COMMANDS.values():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name == module_name:
                continue  # command not built yet
            raise
        module.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UwlabError as exc:
        if os.environ.get("UWLAB_DEBUG"):
            raise
        print(f"uwlab {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except FileNotFoundError as exc:
        if os.environ.get("UWLAB_DEBUG"):
            raise
        print(f"uwlab {args.command}: error: file not found: {exc.filename}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"uwlab {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
