"""The config's sections check themselves when built, and each environment family holds only
the settings it reads."""

from __future__ import annotations

import dataclasses

import pytest

from sarl.config import (
    RANGES,
    RESUMABLE_FIELDS,
    SECTIONS,
    AgentConfig,
    DMCEnvConfig,
    DrivingEnvConfig,
    Section,
    TrainConfig,
    config_file_dict,
    default_config,
    train_config_from_dict,
)


def test_every_section_and_every_method_config_checks_itself_when_built():
    for cls, _ in SECTIONS:
        assert issubclass(cls, Section), cls
    with pytest.raises(ValueError, match=r"env.image_size=4 is out of range: valid values lie in \[8, inf\)"):
        DMCEnvConfig(image_size=4)
    with pytest.raises(ValueError, match=r"agent.lr=-1.0 is out of range: valid values lie in \(0.0, inf\)"):
        dataclasses.replace(AgentConfig(), lr=-1)  # a replace is a construction too
    with pytest.raises(
        ValueError, match="env.compositing='glue' is not valid; valid: \\['skybox', 'paste'\\]"
    ):
        DMCEnvConfig(compositing="glue")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="frames='many' must be an integer"):
        TrainConfig(frames="many")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="env must be a DMCEnvConfig, not AgentConfig; or"):
        TrainConfig(env=AgentConfig())  # type: ignore[arg-type]
    assert AgentConfig(lr=1).lr == 1.0 and isinstance(AgentConfig(lr=1).lr, float)  # int given for a float
    # rules between fields, at construction too
    with pytest.raises(ValueError, match="env.skybox_size=64 is used only by env.compositing='skybox'"):
        DMCEnvConfig(compositing="paste", skybox_size=64)
    with pytest.raises(ValueError, match="agent.log_std_min=3.0 must be at most agent.log_std_max=2.0"):
        AgentConfig(log_std_min=3.0)
    with pytest.raises(ValueError, match="a CARLA setting, which env.backend='highway'"):
        DrivingEnvConfig(backend="highway", carla_host="sim")


def test_each_environment_family_holds_its_own_settings_and_reads_back_as_itself():
    dmc, driving = default_config("cheetah-run"), default_config("driving")
    dmc_env, driving_env = config_file_dict(dmc)["env"], config_file_dict(driving)["env"]
    assert {"compositing", "backgrounds", "num_train_videos"} <= set(dmc_env)
    assert not {"backend", "horizon", "carla_host", "distractions", "driving_backend"} & set(dmc_env)
    assert set(driving_env) == {f.name for f in dataclasses.fields(DrivingEnvConfig)}
    assert not {"compositing", "backgrounds", "num_train_videos", "render_quality"} & set(driving_env)
    assert train_config_from_dict(config_file_dict(dmc)) == dmc
    assert train_config_from_dict(config_file_dict(driving)) == driving
    assert isinstance(train_config_from_dict(config_file_dict(driving)).env, DrivingEnvConfig)
    # the paper's driving settings (Table 3) come with the family
    paper = (driving.env.resolved_action_repeat, driving.agent.batch_size, driving.seed_steps, driving.frames)
    assert paper == (4, 128, 100, 400_000)


def test_the_range_table_and_the_resumable_list_come_from_the_declarations():
    assert RANGES["env.image_size"] == (8, None, False, False)
    assert RANGES["env.num_train_sceneries"] == (1, 3, False, False)
    assert RANGES["env.carla_port"] == (1, 65535, False, False)
    assert {"env.video_dir", "env.carla_host", "env.carla_port", "env.carla_timeout_s", "frames"} <= set(
        RESUMABLE_FIELDS
    )
    assert not {"env.backend", "env.horizon", "env.task", "seed", "agent.lr"} & set(RESUMABLE_FIELDS)


def test_a_stored_sar_run_written_before_the_update_order_resumes_as_it_ran():
    """A SAR config.json written before ``update_order`` existed ran one backward and chose heads
    by ``min``, whatever its variant: it reads back as that, not as the reference variant's
    authors' order; a file that holds the options keeps them."""
    from sarl.objectives.base import resolve_config

    ADDED = ("update_order", "aux_policy_step", "head_select")

    ref = resolve_config(TrainConfig(method="sar", method_options={"variant": "reference"}))
    assert ref.method_options["update_order"] == "authors"
    assert ref.method_options["head_select"] == "max"
    stored = config_file_dict(ref)
    assert resolve_config(train_config_from_dict(stored)).method_options == ref.method_options

    old = {**stored, "method_options": dict(stored["method_options"], head_select="min")}
    del old["method_options"]["update_order"], old["method_options"]["aux_policy_step"]
    got = resolve_config(train_config_from_dict(old)).method_options
    assert [got[k] for k in ADDED] == ["one_backward", "skip", "min"]
    assert got["reward_discount"] == ref.method_options["reward_discount"]  # the rest as stored

    asked = {"method": "sar", "method_options": {"variant": "reference"}}  # format 1: what was asked
    got = resolve_config(train_config_from_dict(asked)).method_options
    assert [got[k] for k in ADDED] == ["one_backward", "skip", "min"]


def test_overrides_that_ask_for_the_reference_variant_get_its_update_order():
    """``--set`` (and ``sarl train --variant``) options are what was asked, not an old file:
    the reference variant asked for on the command line resolves to the authors' order and
    ``max`` heads, with or without other options beside it."""
    from sarl.config import apply_overrides
    from sarl.objectives.base import resolve_config

    for sets in (
        ["method_options.variant=reference"],
        ["method_options.variant=reference", "method_options.num_theta=64"],
    ):
        cfg = apply_overrides(TrainConfig(method="sar"), sets)
        assert "update_order" not in cfg.method_options
        got = resolve_config(cfg).method_options
        assert [got["update_order"], got["aux_policy_step"], got["head_select"]] == [
            "authors",
            "momentum",
            "max",
        ]
    paper = resolve_config(apply_overrides(TrainConfig(method="sar"), ["method_options.num_theta=64"]))
    assert paper.method_options["num_theta"] == 64 and paper.method_options["update_order"] == "one_backward"
