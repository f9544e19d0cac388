"""The docs stay true to the code: every CLI command and exit code is documented."""

from __future__ import annotations

import argparse
import re

from pipeline import errors
from pipeline.__main__ import _parser
from pipeline.stages import STAGE_NAMES
from tests.conftest import REPO

CLI_DOC = (REPO / "docs" / "cli.md").read_text()


def test_every_command_is_documented():
    sub = next(a for a in _parser()._actions if isinstance(a, argparse._SubParsersAction))
    for command in sub.choices:
        assert f"`{command}" in CLI_DOC or f"`{command}`" in CLI_DOC, f"docs/cli.md lacks `{command}`"
    for stage in STAGE_NAMES:
        assert f"`{stage}`" in CLI_DOC, f"docs/cli.md lacks stage `{stage}`"


def test_every_exit_code_is_documented():
    codes = {cls.exit_code for cls in vars(errors).values()
             if isinstance(cls, type) and issubclass(cls, errors.InputError)}
    table = {int(m) for m in re.findall(r"^\| (\d+) \|", CLI_DOC, re.M)}
    assert codes | {0, 1, 6, 130} <= table


def test_readme_commands_exist():
    readme = (REPO / "README.md").read_text()
    for script in re.findall(r"bash (scripts/\S+\.sh)", readme):
        assert (REPO / script).is_file(), script
    assert "bash scripts/test.sh" in (REPO / ".ci" / "run").read_text()
