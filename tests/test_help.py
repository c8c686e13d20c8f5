"""Every option of every command has a description, and its default is shown (issue 18)."""

from __future__ import annotations

import argparse
import importlib

import pytest

from safety.cli import with_defaults_shown

CLIS = ("bci", "eog", "gateway", "plant_sim", "safety")


def _parsers(parser: argparse.ArgumentParser, name: str
             ) -> list[tuple[str, argparse.ArgumentParser]]:
    out = [(name, parser)]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub_name, sub in action.choices.items():
                out += _parsers(sub, f"{name} {sub_name}")
    return out


@pytest.mark.parametrize("cli", CLIS)
def test_every_option_is_described(cli: str) -> None:
    parser = importlib.import_module(f"{cli}.__main__").build_parser()
    missing = [f"{name} {a.option_strings[0]}" for name, p in _parsers(parser, cli)
               for a in p._actions if a.option_strings and not a.help]
    assert not missing, f"options without help: {missing}"


def test_defaults_are_shown() -> None:
    parser = with_defaults_shown(importlib.import_module("bci.__main__").build_parser())
    sub = dict(_parsers(parser, "bci"))["bci calibrate"]
    text = " ".join(sub.format_help().split())
    assert "(default: feet)" in text and "(default: Cz-FCz)" in text


@pytest.mark.parametrize("cli", CLIS)
def test_no_number_option_takes_nan_or_infinity(cli: str) -> None:
    from safety.cli import Bounded

    parser = importlib.import_module(f"{cli}.__main__").build_parser()
    actions = [(name, a) for name, p in _parsers(parser, cli) for a in p._actions]
    plain = [f"{name} {a.option_strings[0]}" for name, a in actions if a.type is float]
    assert not plain, f"float options that would take nan or inf: {plain}"
    checked = [a for _, a in actions if isinstance(a.type, Bounded)]
    if cli != "safety":  # the safety tool has no number options
        assert checked


@pytest.mark.parametrize("value", ["inf", "nan", "-inf", "1e999", "abc"])
def test_a_duration_of_inf_is_a_usage_error_not_a_traceback(
        value: str, capsys: pytest.CaptureFixture[str]) -> None:
    from plant_sim.__main__ import main

    with pytest.raises(SystemExit) as exit_:
        main(["run", "--duration-s", value, "--json"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.rstrip().splitlines()[-1].startswith(
        "python -m plant_sim run: error: argument --duration-s: ")


@pytest.mark.parametrize(("tool", "argv", "says"), [
    ("plant_sim", ["run", "--duration-s", "0"], "--duration-s: must be a number > 0, got '0'"),
    ("plant_sim", ["run", "--target-rpm", "-5"], "--target-rpm: must be a number > 0"),
    ("bci", ["synth", "--out", "x.edf", "--fs-hz", "10"], "--fs-hz: must be a number >= 100 "
                                                         "and <= 2000, got '10'"),
    ("bci", ["synth", "--out", "x.edf", "--n-trials", "-1"], "must be a whole number >= 0"),
    ("bci", ["synth", "--out", "x.edf", "--mains-hz", "55"], "invalid choice: 55.0"),
    ("eog", ["synth", "--out", "x.edf", "--n-per-class", "0"], "must be a whole number >= 1"),
    ("eog", ["detect", "--calibration", "c", "--input", "i", "--chunk-s", "0"], "> 0"),
    ("gateway", ["threshold", "--profile", "p", "--link", "l", "--channel", "9"],
     "--channel: must be a whole number >= 1 and <= 8, got '9'"),
])
def test_numbers_out_of_range_are_usage_errors(tool: str, argv: list[str], says: str,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    main = importlib.import_module(f"{tool}.__main__").main
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    last = capsys.readouterr().err.rstrip().splitlines()[-1]
    assert ": error: argument " in last and says in last, last


@pytest.mark.parametrize("cli", CLIS)
def test_verbosity_options_work_after_every_subcommand_too(cli: str) -> None:
    from safety.cli import with_shared_options_after_command

    parser = with_shared_options_after_command(
        importlib.import_module(f"{cli}.__main__").build_parser())
    subs = [(name, p) for name, p in _parsers(parser, cli) if name != cli]
    assert subs
    for name, p in subs:
        flags = {o for a in p._actions for o in a.option_strings}
        assert {"-q", "--quiet", "--verbose"} <= flags, name


def test_a_quiet_after_the_subcommand_wins_and_one_before_it_is_kept() -> None:
    from safety.cli import with_shared_options_after_command

    parser = with_shared_options_after_command(
        importlib.import_module("bci.__main__").build_parser())
    after = parser.parse_args(["synth", "--out", "x.edf", "-q"])
    before = parser.parse_args(["-q", "synth", "--out", "x.edf"])
    neither = parser.parse_args(["synth", "--out", "x.edf"])
    assert after.quiet and before.quiet and not neither.quiet
    assert parser.parse_args(["synth", "--out", "x.edf", "-v", "-v"]).verbose == 2
