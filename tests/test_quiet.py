"""Quiet by default: dm_control's per-env deprecation noise is filtered where it is raised,
``--verbose`` shows it, and nothing else is filtered."""

from __future__ import annotations

import logging

import pytest

from sarl.config import DMCEnvConfig
from sarl.envs import make_env
from sarl.quiet import set_verbose

pytestmark = pytest.mark.rendering

NOISE = "compiler attribute 'settotalmass' is deprecated"


def _absl_messages(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == "absl"]


def test_known_noise_is_dropped_by_default_and_shown_when_verbose(caplog, monkeypatch):
    monkeypatch.setenv("SARL_VERBOSE", "0")
    caplog.set_level(logging.WARNING)
    make_env(DMCEnvConfig(task="cheetah-run", image_size=32, backgrounds="none"), "train", 0).close()
    assert not any(NOISE in m for m in _absl_messages(caplog))
    # The filter lives only while sarl builds the env: other absl warnings still pass, after it.
    logging.getLogger("absl").warning("a real problem")
    assert "a real problem" in _absl_messages(caplog)
    assert not logging.getLogger("absl").filters
    caplog.clear()
    set_verbose(True)
    make_env(DMCEnvConfig(task="cheetah-run", image_size=32, backgrounds="none"), "train", 0).close()
    assert any(NOISE in m for m in _absl_messages(caplog))


def test_cli_verbose_flag_sets_the_switch_for_child_processes(monkeypatch, tmp_path):
    import os

    from sarl.cli import main

    monkeypatch.setenv("SARL_VERBOSE", "0")
    assert main(["eval", str(tmp_path / "missing"), "--verbose"]) == 2  # fails fast: no run dir
    assert os.environ["SARL_VERBOSE"] == "1"
    monkeypatch.setenv("SARL_VERBOSE", "0")
    assert main(["--verbose", "eval", str(tmp_path / "missing")]) == 2
    assert os.environ["SARL_VERBOSE"] == "1"
