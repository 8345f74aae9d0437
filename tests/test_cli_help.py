"""What a new user reads first (issue 23, item 5): every command's --help, and text that goes through rich.

- no ``<bool>`` after a flag (``--force``, ``--help``, ``--plots/--no-plots``): typer's rich
  help printed a flag's type as if it took a value (auvfleet.cli.common._flags_take_no_value);
- every option has help text, and an option with a fixed set of values lists them
  (``--engine <auto|batch|event>``);
- user-facing text is escaped from rich markup: ``[leadership]`` in the batch engine's
  refusal, ``P[w in E(...)]`` in the plan's table, a scenario's own description.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import typer.main
from typer.testing import CliRunner

from auvfleet.cli import app

from .conftest import EXAMPLES

runner = CliRunner()


def _commands() -> list[tuple[list[str], object]]:
    """Every command and group of the CLI, nested ones included, as (argv path, command)."""
    found = []

    def walk(cmd: object, path: list[str]) -> None:
        found.append((path, cmd))
        for name, sub in sorted(getattr(cmd, "commands", {}).items()):
            walk(sub, [*path, name])

    walk(typer.main.get_command(app), [])
    return found


COMMANDS = _commands()
IDS = [" ".join(path) or "auvfleet" for path, _ in COMMANDS]


def _help(path: list[str]) -> str:
    res = runner.invoke(app, [*path, "--help"], env={"COLUMNS": "250"})
    assert res.exit_code == 0, res.output
    return res.output


def test_every_command_is_walked() -> None:
    names = {" ".join(path) for path, _ in COMMANDS}
    assert {"run", "plan", "sweep", "examples", "examples copy", "view", "world", "agent"} <= names


@pytest.mark.parametrize("path", [p for p, _ in COMMANDS], ids=IDS)
def test_help_shows_no_type_after_a_flag(path: list[str]) -> None:
    shown = _help(path)
    assert "<bool>" not in shown, shown
    assert re.search(r"--help\s+Show this message", shown), shown


@pytest.mark.parametrize(("path", "cmd"), COMMANDS, ids=IDS)
def test_every_option_has_help_and_choices_are_listed(path: list[str], cmd: object) -> None:
    shown = _help(path)
    for param in cmd.params:
        if param.param_type_name != "option" or param.hidden:
            continue
        assert param.help, f"auvfleet {' '.join(path)} {param.opts[0]}: no help text"
        desc = getattr(param, "type_descriptor", None)  # typer >= 0.2x; older ones: click's Choice
        choices = (desc.choices if desc.is_choice else None) if desc is not None else \
            getattr(getattr(param, "type", None), "choices", None)
        if choices:
            listed = "|".join(str(getattr(c, "value", c)) for c in choices)
            assert f"<{listed}>" in shown.replace(" ", "").replace("\n", "").replace("│", ""), (param.opts, shown)


def test_engine_and_plan_strategy() -> None:
    assert "<auto|batch|event>" in _help(["sweep"])
    plan = _help(["plan"])
    assert re.search(r"--strategy\s+<h1\|h2>\s+the leader's control law", plan), plan


def test_a_flag_still_works_and_takes_no_value(tmp_path: Path) -> None:
    """Hiding the type changes the help only: ``--json`` is still a flag."""
    res = runner.invoke(app, ["plan", str(EXAMPLES / "example3.toml"), "--json"])
    assert res.exit_code == 0 and res.output.lstrip().startswith("{")


def _with_leadership(tmp_path: Path, description: str = "") -> Path:
    text = (EXAMPLES / "example3.toml").read_text(encoding="utf-8")
    if description:
        text = re.sub(r'^description = ".*"$', f'description = "{description}"', text, flags=re.M)
    path = tmp_path / "lead.toml"
    path.write_text(text + "\n[leadership]\ntakeover_rounds = 1\n", encoding="utf-8")
    return path


def test_the_batch_engines_refusal_names_leadership(tmp_path: Path) -> None:
    res = runner.invoke(app, ["sweep", str(_with_leadership(tmp_path)), "--engine", "batch", "--seeds", "2",
                              "--out", str(tmp_path / "sw")])
    assert res.exit_code == 2
    assert "does not model [leadership] succession" in res.output, res.output


def test_markup_in_a_scenario_and_in_the_plan_is_printed_as_written(tmp_path: Path) -> None:
    path = _with_leadership(tmp_path, description="see [bold]this[/bold] and [leadership]")
    res = runner.invoke(app, ["plan", str(path)], env={"COLUMNS": "250"})
    assert res.exit_code == 0, res.output
    assert "see [bold]this[/bold] and [leadership]" in res.output
    assert "P[w in E(mu, k^2 Sigma)]" in res.output


def test_an_error_naming_a_bracketed_path_keeps_it(tmp_path: Path) -> None:
    folder = tmp_path / "[red]runs"
    folder.mkdir()
    res = runner.invoke(app, ["record", str(folder)])
    assert res.exit_code == 2 and "[red]runs" in res.output, res.output
