"""The import contracts of pyproject.toml hold: one-way layers and no cycles (docs/architecture.md).

A lower layer importing a higher one, or two modules of one package importing each other,
fails here with import-linter's report naming the offending import lines.
"""

from __future__ import annotations

import logging
import sys

import pytest
from helpers import REPO
from importlinter.api import read_configuration
from importlinter.cli import lint_imports

PYPROJECT = REPO / "pyproject.toml"


def test_layers_and_acyclic_contracts_are_configured() -> None:
    contracts = {c["id"]: c for c in read_configuration(str(PYPROJECT))["contracts_options"]}
    assert contracts["layers"]["type"] == "layers"
    assert contracts["layers"]["exhaustive"] in (True, "true", "True")
    assert contracts["acyclic"]["type"] == "acyclic_siblings"


def test_import_contracts_are_kept(capsys: pytest.CaptureFixture[str],
                                   monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(REPO)
    monkeypatch.setattr(sys, "path", list(sys.path))  # lint_imports prepends the working dir
    enabled = [lg for lg in logging.Logger.manager.loggerDict.values()
               if isinstance(lg, logging.Logger) and not lg.disabled]
    try:
        status = lint_imports(str(PYPROJECT), no_cache=True, no_logo=True)
    finally:  # it configures logging with disable_existing_loggers: avio's warnings must stay
        for lg in enabled:
            lg.disabled = False
    assert status == 0, capsys.readouterr().out
