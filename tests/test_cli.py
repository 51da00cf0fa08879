"""The `vitac` command dispatches lazily and reports unknown commands clearly."""
from __future__ import annotations

from vitac.cli import COMMANDS, main


def test_help_lists_every_command(capsys):
    """`vitac --help` names every sub-command."""
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in COMMANDS:
        assert name in out


def test_unknown_command_exits_2(capsys):
    """An unknown command is refused with exit status 2 and names the choices."""
    assert main(["frobnicate"]) == 2
    assert "frobnicate" in capsys.readouterr().err
