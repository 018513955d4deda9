"""`uwlab` command line: one sub-command per module, thin over the library.

Exit codes: 0 ok, 1 runtime failure, 2 usage or input error. Errors are one line on
stderr, never a traceback (set UWLAB_DEBUG=1 to see it). The commands are listed in
:data:`uwlab.cli.registry.COMMANDS`; one that fails to import stops the command line with
exit status 1 and a message naming the module and the exception.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from uwlab import __version__
from uwlab.cli.registry import COMMANDS, CommandLoadError, load_command_module
from uwlab.errors import UwlabError

__all__ = ["COMMANDS", "build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="uwlab", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"uwlab {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module_name in COMMANDS.values():
        load_command_module(module_name).add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        parser = build_parser()
    except CommandLoadError as exc:
        if os.environ.get("UWLAB_DEBUG"):
            raise
        print(f"uwlab: error: {exc}", file=sys.stderr)
        return exc.exit_code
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
