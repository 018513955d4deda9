"""The registry of ``uwlab`` command modules and the loader that fails loudly.

A command module has ``add_parser(subparsers)`` (which must ``set_defaults(func=run)``) and
``run(args) -> int``. Adding a command is one line in :data:`COMMANDS` (or, for a
``uwlab calibrate`` sub-command, in :data:`uwlab.cli.calibrate.EXTERNAL`). A module that is
listed but does not import is an error of the installation, never a command to drop quietly.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from uwlab.errors import UwlabError

__all__ = ["COMMANDS", "CommandLoadError", "load_command_module"]

#: sub-command name -> module with ``add_parser(subparsers)`` and ``run(args) -> int``
COMMANDS: dict[str, str] = {
    "simulate": "uwlab.cli.simulate",
    "restore": "uwlab.cli.restore",
    "capture": "uwlab.cli.capture",
    "calibrate": "uwlab.cli.calibrate",
    "visibility": "uwlab.cli.visibility",
    "lights": "uwlab.cli.lights",
    "rig": "uwlab.cli.rig",
    "demo": "uwlab.cli.demo",
}


class CommandLoadError(UwlabError, ImportError):
    """A command module listed in the registry failed to import (names module and cause)."""

    exit_code = 1


def load_command_module(module_name: str) -> ModuleType:
    """Import a command module; any failure becomes :class:`CommandLoadError`.

    The message names the module and the exception, e.g. ``command module
    uwlab.cli.restore failed to import: ModuleNotFoundError: No module named 'dask'``.
    """
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:
        raise CommandLoadError(
            f"command module {module_name} failed to import: {type(exc).__name__}: {exc}"
        ) from exc
    for attr in ("add_parser", "run"):
        if not callable(getattr(module, attr, None)):
            raise CommandLoadError(f"command module {module_name} has no {attr}() function")
    return module
