"""The ``dt2c`` commands' help: every ``--set`` example it gives is a key the scenario loader
accepts."""

import re

import pytest

from dt2c_drake.cli import COMMANDS
from dt2c_drake.cli import main as dt2c
from dt2c_drake.sim.scenario import load_scenario


def help_text(words: tuple[str, ...], capsys) -> str:
    with pytest.raises(SystemExit) as exit_info:
        dt2c([*words, "--help"])
    assert exit_info.value.code == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("words", [("run",), ("benchmark",), ("profile",), ("bench", "speed"),
                                   ("study",)], ids=" ".join)
def test_every_set_example_in_the_help_is_accepted(words, capsys):
    assert words in COMMANDS
    text = help_text(words, capsys)
    # the examples: lower-case keys (the usage line's KEY=VALUE is the metavar)
    examples = [e.rstrip(":,;.)") for e in re.findall(r"--set\s+([a-z_][\w.]*=\S+)", text)]
    assert examples, f"dt2c {' '.join(words)} --help gives no --set example"
    for example in examples:
        load_scenario("static_target", [example])  # raises ConfigError naming a bad key
