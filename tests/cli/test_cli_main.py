"""`uwlab` fails loudly when a command module cannot load (issue 8)."""

from __future__ import annotations

import sys
import textwrap

import pytest

from uwlab.cli import calibrate as cli_calibrate
from uwlab.cli import registry
from uwlab.cli.main import build_parser, main


@pytest.fixture
def broken_module(tmp_path, monkeypatch):
    """A command module whose import fails on a missing dependency."""
    name = "uwlab_test_broken_command"
    (tmp_path / f"{name}.py").write_text(
        textwrap.dedent(
            """
            import uwlab_no_such_dependency  # noqa: F401

            def add_parser(sub):
                sub.add_parser("broken")

            def run(args):
                return 0
            """
        )
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, name, raising=False)
    return name


def test_every_registered_command_loads():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert set(registry.COMMANDS) <= set(sub.choices)


def test_broken_command_module_fails_loudly(broken_module, monkeypatch, capsys):
    monkeypatch.setitem(registry.COMMANDS, "broken", broken_module)
    monkeypatch.delenv("UWLAB_DEBUG", raising=False)
    status = main(["simulate", "--help"])
    err = capsys.readouterr().err
    assert status == 1
    assert broken_module in err
    assert "ModuleNotFoundError" in err
    assert "uwlab_no_such_dependency" in err
    assert err.count("\n") == 1  # one line, no traceback


def test_broken_command_module_raises_with_debug(broken_module, monkeypatch):
    monkeypatch.setitem(registry.COMMANDS, "broken", broken_module)
    monkeypatch.setenv("UWLAB_DEBUG", "1")
    with pytest.raises(registry.CommandLoadError, match=broken_module) as info:
        main(["simulate", "--help"])
    assert isinstance(info.value.__cause__, ModuleNotFoundError)


def test_missing_command_module_is_not_dropped(monkeypatch, capsys):
    monkeypatch.setitem(registry.COMMANDS, "ghost", "uwlab.cli.no_such_command")
    monkeypatch.delenv("UWLAB_DEBUG", raising=False)
    assert main(["simulate", "--help"]) == 1
    assert "uwlab.cli.no_such_command" in capsys.readouterr().err


def test_command_module_without_run_is_rejected(tmp_path, monkeypatch):
    name = "uwlab_test_half_command"
    (tmp_path / f"{name}.py").write_text("def add_parser(sub):\n    pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, name, raising=False)
    with pytest.raises(registry.CommandLoadError, match="no run"):
        registry.load_command_module(name)


def test_broken_calibrate_subcommand_fails_loudly(broken_module, monkeypatch, capsys):
    monkeypatch.setitem(cli_calibrate.EXTERNAL, "broken", broken_module)
    monkeypatch.delenv("UWLAB_DEBUG", raising=False)
    assert main(["simulate", "--help"]) == 1
    assert broken_module in capsys.readouterr().err


def test_restore_parser_lists_every_solver():
    """`uwlab restore --method` offers exactly the solvers (a literal list, so that
    building the parser does not import them)."""
    from uwlab.cli.restore import METHOD_NAMES
    from uwlab.restore.solvers import METHODS

    assert sorted(METHOD_NAMES) == sorted(METHODS)


def test_building_the_parser_does_not_import_the_solvers():
    """Every command builds the whole parser: the restoration stack (a second of imports)
    and scipy.stats (0.5 s) stay out of `uwlab simulate`'s start-up."""
    import subprocess

    code = (
        "import sys; from uwlab.cli.main import build_parser; build_parser(); "
        "import uwlab.model.render, uwlab.model.multiple; "
        "print(sorted(m for m in sys.modules if m.startswith(('uwlab.restore', 'scipy.stats'))))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout
