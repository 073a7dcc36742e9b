"""Every option of every command has a help line that shows its default; the top-level help is accurate."""

import argparse

import pytest

from tiltcal.cli.main import main
from tiltcal.cli.parser import build_parser


def _parsers(parser, path=()):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, (*path, name))


PARSERS = list(_parsers(build_parser()))


@pytest.mark.parametrize("path, parser", PARSERS, ids=[" ".join(p) or "tiltcal" for p, _ in PARSERS])
def test_every_option_has_help_and_shows_its_default(path, parser):
    formatter = parser._get_formatter()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            continue
        assert action.help and action.help.strip(), f"{' '.join(path)} {action.dest}: no help"
        if action.option_strings and not any(action.default is v for v in (None, False, argparse.SUPPRESS)):
            text = formatter._get_help_string(action)
            assert "default" in text, f"{' '.join(path)} {action.option_strings[0]}: default not shown"


def test_help_shows_the_defaults_a_user_asked_for(capsys):
    for argv, shown in [
        (["simulate", "--help"], "(default: 0.1)"),
        (["calibrate", "--help"], "(default: residual)"),
        (["calibrate", "--help"], "(default: reprojection)"),
        (["demo", "--help"], "(default: 0)"),
    ]:
        with pytest.raises(SystemExit):
            main(argv)
        assert shown in " ".join(capsys.readouterr().out.split())


def test_the_top_level_help_says_what_detect_finds(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "ChArUco" in out and "circle grid" in out and "laser lines" in out


def test_python_m_tiltcal_is_the_command_line():
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "tiltcal", "--version"], capture_output=True, text=True, check=True)
    assert out.stdout.strip().startswith("tiltcal")


def test_a_bare_tiltcal_says_where_the_commands_are(capsys):
    with pytest.raises(SystemExit) as stop:
        main([])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and err.count("\n") == 1
    assert err.startswith("tiltcal: error: no command given: `tiltcal --help` lists them")
