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
    ADDED = ("update_order", "aux_policy_step", "head_select")

    ref = TrainConfig(method="sar", method_options={"variant": "reference"}).resolved()
    assert ref.method_options["update_order"] == "authors"
    assert ref.method_options["head_select"] == "max"
    stored = config_file_dict(ref)
    assert train_config_from_dict(stored).resolved().method_options == ref.method_options

    old = {**stored, "method_options": dict(stored["method_options"], head_select="min")}
    del old["method_options"]["update_order"], old["method_options"]["aux_policy_step"]
    got = train_config_from_dict(old).resolved().method_options
    assert [got[k] for k in ADDED] == ["one_backward", "skip", "min"]
    assert got["reward_discount"] == ref.method_options["reward_discount"]  # the rest as stored

    asked = {"method": "sar", "method_options": {"variant": "reference"}}  # format 1: what was asked
    got = train_config_from_dict(asked).resolved().method_options
    assert [got[k] for k in ADDED] == ["one_backward", "skip", "min"]


def test_overrides_that_ask_for_the_reference_variant_get_its_update_order():
    """``--set`` (and ``sarl train --variant``) options are what was asked, not an old file:
    the reference variant asked for on the command line resolves to the authors' order and
    ``max`` heads, with or without other options beside it."""
    from sarl.config import apply_overrides

    for sets in (
        ["method_options.variant=reference"],
        ["method_options.variant=reference", "method_options.num_theta=64"],
    ):
        cfg = apply_overrides(TrainConfig(method="sar"), sets)
        assert "update_order" not in cfg.method_options
        got = cfg.resolved().method_options
        assert [got["update_order"], got["aux_policy_step"], got["head_select"]] == [
            "authors",
            "momentum",
            "max",
        ]
    paper = apply_overrides(TrainConfig(method="sar"), ["method_options.num_theta=64"]).resolved()
    assert paper.method_options["num_theta"] == 64 and paper.method_options["update_order"] == "one_backward"


def test_a_train_config_checks_its_method_and_its_options_when_built():
    """A config that exists is valid: a method no one declares, an option its method lacks, a
    value out of its range and options that contradict each other are refused at construction
    (a replace is a construction too), with the valid names."""
    with pytest.raises(
        ValueError,
        match=r"unknown method 'sra'; did you mean 'sar'\? "
        r"valid methods: \['drq', 'cresp', 'curl', 'dbc', 'sar'\]",
    ):
        TrainConfig(method="sra")
    with pytest.raises(ValueError, match="unknown method 'nope'"):
        dataclasses.replace(TrainConfig(), method="nope")
    with pytest.raises(
        ValueError, match=r"unknown option\(s\) \['num_thetas'\] for method 'sar'; did you mean 'num_theta'"
    ):
        TrainConfig(method="sar", method_options={"num_thetas": 3})
    with pytest.raises(ValueError, match=r"method_options.num_theta=0 is out of range"):
        TrainConfig(method="cresp", method_options={"num_theta": 0})
    with pytest.raises(ValueError, match=r"method_options.top_k=9 must be in \[1, num_heads=7\]"):
        TrainConfig(method="sar", method_options={"variant": "reference", "top_k": 9})
    with pytest.raises(ValueError, match="method_options.min_sigma=2.0 must be at most max_sigma=1.0"):
        TrainConfig(method="dbc", method_options={"min_sigma": 2.0, "max_sigma": 1.0})
    with pytest.raises(ValueError, match=r"method 'drq' takes no method options, got \['seq_len'\]"):
        TrainConfig(method="drq", method_options={"seq_len": 2})
    with pytest.raises(ValueError, match="unknown option"):  # the options follow the method
        dataclasses.replace(TrainConfig(method="dbc", method_options={"bisim_coef": 1.0}), method="curl")


@pytest.mark.parametrize(
    "method, options, updates, window",
    [
        ("drq", {}, 1, 1),
        ("sar", {}, 1, 5),
        ("sar", {"variant": "reference"}, 1, 5),
        ("sar", {"updates_per_step": 2, "seq_len": 3}, 2, 3),
        ("cresp", {}, 1, 5),
        ("cresp", {"variant": "reference"}, 2, 5),
        ("curl", {}, 1, 1),
        ("dbc", {}, 1, 1),
    ],
)  # fmt: skip
def test_resolved_is_the_config_a_run_runs_and_is_idempotent(method, options, updates, window):
    """``resolved()``: every method option concrete (the variant's values filled in), the learner
    fields left to the method taken from it (a value the user set wins), the environment's
    defaults filled in; resolving again changes nothing, and the objective built from the
    resolved options samples the windows the replay rules read."""
    from sarl.config.methods import method_options, window_length

    cfg = TrainConfig(method=method, method_options=options)
    ran = cfg.resolved()
    assert ran.resolved() == ran and ran.resolved(cfg) == ran
    assert ran.agent.updates_per_step == updates and ran.env.action_repeat == 8
    assert (
        dataclasses.replace(cfg, agent=AgentConfig(updates_per_step=3)).resolved().agent.updates_per_step == 3
    )
    assert window_length(method_options(method, ran.method_options)) == window
    if method == "drq":
        assert ran.method_options == {}
        return
    assert set(ran.method_options) == {f.name for f in dataclasses.fields(method_options(method, {}))}  # type: ignore[arg-type]
    assert all(
        v is not None
        for k, v in ran.method_options.items()
        if k not in ("lr", "projection_dim", "top_k", "discount")
    )
    if options.get("variant") == "reference":
        assert ran.method_options["num_heads"] == 7 and ran.method_options["target_scale"] == pytest.approx(
            1.5707963
        )
    assert train_config_from_dict(config_file_dict(ran)) == ran  # config.json holds it as it is


def test_a_resume_that_asks_for_auto_precision_keeps_the_stored_one():
    """As a resume of a stored config, ``agent.precision="auto"`` is the precision the run
    started with; a concrete ask is kept (and a resume compares it), a new run's ``auto`` is left
    to the trainer's device."""
    stored = TrainConfig(agent=AgentConfig(precision="bf16")).resolved()
    auto = TrainConfig(agent=AgentConfig(precision="auto"), frames=5000)
    assert auto.resolved(stored).agent.precision == "bf16" and auto.resolved(stored).frames == 5000
    assert auto.resolved().agent.precision == "auto"
    assert TrainConfig().resolved(stored).agent.precision == "fp32"


def test_the_settings_layer_imports_no_torch():
    """The method registry and every method's options are settings: building and resolving a
    config of each method, and listing the methods, imports no torch."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from sarl.config import TrainConfig\n"
        "from sarl.config.methods import available_methods, headline_method, method_order\n"
        "for m in available_methods():\n"
        "    TrainConfig(method=m).resolved()\n"
        "TrainConfig(method='sar', method_options={'variant': 'reference'}).resolved()\n"
        "print(available_methods(), method_order(), headline_method())\n"
        "assert 'torch' not in sys.modules, 'torch imported'\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == (
        "['drq', 'cresp', 'curl', 'dbc', 'sar'] ['curl', 'dbc', 'drq', 'cresp', 'sar'] sar"
    )
