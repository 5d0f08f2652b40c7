"""The command line's root: every command listed without importing its module."""

import importlib
import logging
import subprocess
import sys

import pytest
import typer
from typer.testing import CliRunner

from coopsense.cli.app import COMMANDS, LogLines, app, load_command

HEAVY = ("numpy", "zenoh", "pydantic", "matplotlib")

_PRINT_HELP = f"""
import atexit, sys
atexit.register(lambda: print(sorted(m for m in {HEAVY!r} if m in sys.modules), file=sys.stderr))
sys.argv = ["coopsense", "--help"]
from coopsense.cli.app import main
main()
"""


def test_help_lists_every_command_and_imports_nothing_heavy() -> None:
    done = subprocess.run(
        [sys.executable, "-c", _PRINT_HELP],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
        env={"PYTHONDONTWRITEBYTECODE": "1", "COLUMNS": "200", "PATH": ""},
    )
    assert done.returncode == 0, done.stderr
    assert done.stderr.strip().splitlines()[-1] == "[]"
    for name, (_, short_help) in COMMANDS.items():
        assert f" {name} " in done.stdout
        assert short_help in done.stdout


@pytest.mark.parametrize("name", list(COMMANDS))
def test_the_listed_help_is_the_commands_own(name: str) -> None:
    command = load_command(name)
    assert command.name == name
    assert (command.help or "").strip().splitlines()[0] == COMMANDS[name][1]


@pytest.mark.parametrize("module", sorted({module for module, _ in COMMANDS.values()}))
def test_every_command_a_module_declares_is_listed(module: str) -> None:
    holder = typer.Typer()
    importlib.import_module(module).register(holder)
    declared = set(typer.main.get_group(holder).commands)
    assert declared <= set(COMMANDS)
    assert declared == {name for name, (mod, _) in COMMANDS.items() if mod == module}


@pytest.mark.parametrize(
    ("args", "said"),
    [
        (["watch", "--interval", "soon"], "Invalid value for '--interval'"),
        (["nosuch"], "No such command 'nosuch'"),
        (["fault"], "Missing argument"),
    ],
)
def test_a_usage_error_is_one_line_in_our_style(args: list[str], said: str) -> None:
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2
    assert result.stderr.startswith(f"coopsense: {said}")
    assert result.stderr.count("\n") == 1


def _record(level: int, message: str, *, failed: bool = False) -> logging.LogRecord:
    exc_info = None
    if failed:
        try:
            raise ValueError("deep inside")
        except ValueError:
            exc_info = sys.exc_info()
    return logging.LogRecord("coopsense.parts", level, "x.py", 1, message, (), exc_info)


def test_an_error_in_a_parts_log_is_one_line_in_our_style_and_a_notice_keeps_its_part() -> None:
    quiet = LogLines(verbose=False)
    assert quiet.format(_record(logging.ERROR, "SensorHost failed: the world\nwent away")) == (
        "coopsense: SensorHost failed: the world went away"
    )
    bug = quiet.format(_record(logging.ERROR, "SensorHost failed: oops", failed=True))
    assert bug == "coopsense: SensorHost failed: oops (coopsense -v ... shows its traceback)"
    loud = LogLines(verbose=True).format(_record(logging.ERROR, "failed: oops", failed=True))
    assert loud.startswith("coopsense: failed: oops\nTraceback")
    assert "ValueError: deep inside" in loud
    notice = quiet.format(_record(logging.WARNING, "sensor 3 is back"))
    assert notice.endswith(" coopsense.parts WARNING sensor 3 is back")


_LEAVE = """
import atexit, sys
atexit.register(lambda: print("exit handlers ran", file=sys.stderr))
sys.argv = ["coopsense", *sys.argv[1:]]
from coopsense.cli.app import main
main()
"""


@pytest.mark.parametrize(
    ("args", "code", "said"),
    [(["nosuch"], 2, "coopsense: No such command 'nosuch'"), (["--help"], 0, "")],
)
def test_the_process_leaves_with_the_commands_code_its_exit_handlers_run(
    args: list[str], code: int, said: str
) -> None:
    """main leaves by os._exit, skipping the interpreter's finalization: the command's code,
    what it printed, and every exit handler (zenoh sessions are closed in one) still come."""
    done = subprocess.run(
        [sys.executable, "-c", _LEAVE, *args],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == code
    assert done.stderr.startswith(said)
    assert done.stderr.rstrip().endswith("exit handlers ran")
    if code == 0:
        assert "Usage" in done.stdout  # printed, and flushed before the exit
