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
