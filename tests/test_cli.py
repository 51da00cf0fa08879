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


def test_a_reader_that_leaves_early_ends_the_command_quietly(tmp_path):
    """`vitac CMD | head -1`: when the reader closes the pipe, the command exits with 141
    (128 + SIGPIPE) and prints no BrokenPipeError traceback."""
    import subprocess
    import sys

    (tmp_path / "chatty.py").write_text(
        "def add_arguments(parser):\n    pass\n\n"
        "def run(args):\n    for i in range(200000):\n        print('line', i)\n    return 0\n")
    code = ("import sys; sys.path.insert(0, sys.argv[1]); from vitac.cli import COMMANDS, main; "
            "COMMANDS['chatty'] = ('chatty', 'prints a lot'); sys.exit(main(['chatty']))")
    proc = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    assert proc.stdout.readline().startswith(b"line 0")
    proc.stdout.close()
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 141, err.decode()[-2000:]
    assert b"Traceback" not in err and b"BrokenPipeError" not in err, err.decode()[-2000:]
