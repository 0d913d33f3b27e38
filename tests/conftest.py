"""Shared fixtures: deterministic torch, the repository paths."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hypothesis import settings

# Property tests are part of a deterministic suite: fixed example generation and no example
# database. A saved failing example would otherwise be replayed by every later run (in a
# mutation run, by every later mutant, each then counted as killed).
settings.register_profile("aeronet", derandomize=True, database=None, print_blob=True)
settings.load_profile("aeronet")

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = sorted((ROOT / "scenarios").glob("*.yaml"))


@pytest.fixture(autouse=True)
def _deterministic_torch() -> None:
    torch.manual_seed(0)
    torch.set_num_threads(1)


@pytest.fixture
def paper_yaml() -> Path:
    return ROOT / "scenarios" / "paper.yaml"


def require_plugin_package(dist: str) -> None:
    """The repository's plugin packages (``plugins/``) are part of the README's set-up, so a
    test that needs one *fails* when it is missing: a deleted or uninstalled package must not
    turn into a quiet skip. ``AERONET_ALLOW_MISSING_PLUGINS=1`` downgrades that to a skip for a
    partial install (``pip install -e .`` only)."""
    import os
    from importlib import metadata

    try:
        metadata.distribution(dist)
    except metadata.PackageNotFoundError:
        why = (
            f"distribution {dist!r} is not installed, so its entry points do not exist: "
            f"pip install -e plugins/{dist} (the README's set-up and .ci/run do this)"
        )
        if os.environ.get("AERONET_ALLOW_MISSING_PLUGINS") == "1":
            pytest.skip(why)
        pytest.fail(why)
