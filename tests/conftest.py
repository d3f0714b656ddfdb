"""Shared fixtures: everything builds from config/paper.yaml, the configuration of the paper."""
from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from hypothesis import settings

from rtexo.config import load_config

REPO = Path(__file__).resolve().parents[1]
PAPER_YAML = REPO / "config" / "paper.yaml"

# The numeric properties run pure-Python loops whose first call may be slow (imports, scipy
# designs); a per-example deadline would only make them flaky.
# `pytest --hypothesis-profile=stress` searches ten times harder.
settings.register_profile("rtexo", deadline=None)
settings.register_profile("stress", deadline=None, max_examples=1000)
settings.load_profile("rtexo")


@pytest.fixture(scope="session")
def paper_yaml_path() -> Path:
    return PAPER_YAML


@pytest.fixture(scope="session")
def paper_yaml() -> dict:
    """The raw YAML of the paper's config, for tests that mutate it (copy before changing)."""
    return yaml.safe_load(PAPER_YAML.read_text(encoding="utf-8"))


@pytest.fixture(scope="session")
def cfg():
    """The validated paper configuration (frozen, so sharing it across tests is safe)."""
    return load_config(PAPER_YAML)


@pytest.fixture(scope="session")
def theta(cfg):
    """The arm's dynamic parameters (46)."""
    return cfg.robot.theta
