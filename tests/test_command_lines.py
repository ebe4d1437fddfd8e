"""Every command's options: spelt lower-case-with-hyphens, each with a meaning and its default in
``--help``, grouped, and never taken by an abbreviation."""
import argparse
import importlib
import re

import pytest

from sim.config import add_dataclass_args, field_docs, option_name

COMMANDS = ["sim.preview", "sim.show", "hitl.log", "hitl.ask", "oracles.panel", "studies.clone",
            "studies.ten_users.cli", "studies.ten_users.summary", "studies.results", "studies.preference_bench",
            "studies.rater_noise", "studies.strokes.gan", "studies.strokes.lstm", "studies.transfer", "studies.bench"]
SPELLING = re.compile(r"^--[a-zA-Z0-9]+(-[a-zA-Z0-9]+)*$")


class _Parsed(Exception):
    def __init__(self, parser):
        self.parser = parser


def parser_of(module: str) -> argparse.ArgumentParser:
    """The parser a command's ``main`` builds, caught as it starts parsing (nothing runs)."""
    def catch(self, *args, **kwargs):
        raise _Parsed(self)

    mp = pytest.MonkeyPatch()
    mp.setattr(argparse.ArgumentParser, "parse_args", catch)
    try:
        importlib.import_module(module).main([])
    except _Parsed as got:
        return got.parser
    finally:
        mp.undo()
    raise AssertionError(f"{module}.main did not parse its arguments")


def options(parser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from options(sub)
        elif action.option_strings:
            yield action


@pytest.mark.parametrize("module", COMMANDS)
def test_every_option_is_spelt_with_hyphens_and_says_what_it_is(module):
    parser = parser_of(module)
    assert parser.allow_abbrev is False, module
    for action in options(parser):
        long = [o for o in action.option_strings if o.startswith("--")]
        assert long and all(SPELLING.match(o) for o in long), (module, action.option_strings)
        assert action.help and action.help != argparse.SUPPRESS and len(action.help) > 8, (module, long)


def test_a_study_option_is_never_taken_by_its_prefix(capsys):
    from studies.ten_users.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["--user", "Ada"])
    assert exc.value.code == 2 and "unrecognized arguments: --user Ada" in capsys.readouterr().err


def test_the_help_of_a_dataclass_option_is_its_fields_comment_and_default():
    from dataclasses import dataclass
    from typing import ClassVar

    @dataclass
    class Demo:
        OPTION_GROUPS: ClassVar[dict] = {"display": ("quiet",)}
        N_p: int = 6  # trajectory points (eq. 4)
        reward_scale: str = "standardized"  # "paper" or "standardized": how eq. 12 adds D and H
        #                                      (a second line of the same comment)
        quiet: bool = False  # no progress at all

    assert field_docs(Demo) == {"N_p": "trajectory points (eq. 4)", "quiet": "no progress at all",
                                "reward_scale": '"paper" or "standardized": how eq. 12 adds D and H '
                                                "(a second line of the same comment)"}
    ap = argparse.ArgumentParser()
    add_dataclass_args(ap, Demo, prefix="hitl-", title="learner")
    text = ap.format_help()
    assert "--hitl-N-p INT" in text and "trajectory points (eq. 4) (default 6)" in text
    assert "learner:" in text and "display:" in text and "(default false)" in text
    assert vars(ap.parse_args(["--hitl-N-p", "8", "--hitl-quiet"])) == {
        "hitl-N_p": "8", "hitl-reward_scale": None, "hitl-quiet": "true"}
    assert option_name("efficiency_users") == "--efficiency-users"


@pytest.mark.parametrize("cls", ["studies.ten_users.config:StudyConfig", "hitl.config:HitlConfig",
                                 "studies.strokes.gan:StrokesGanConfig", "studies.strokes.lstm:StrokesLstmConfig",
                                 "studies.transfer:TransferConfig", "studies.clone:CloneConfig",
                                 "studies.rater_noise:RaterNoiseConfig"])
def test_every_field_of_a_commands_config_has_a_meaning(cls):
    from dataclasses import fields

    module, name = cls.split(":")
    klass = getattr(importlib.import_module(module), name)
    docs = field_docs(klass)
    assert [f.name for f in fields(klass) if not docs.get(f.name)] == []
