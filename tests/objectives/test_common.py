"""The objective registry, option checks and the rules between a method and the run's fields."""

from __future__ import annotations

import dataclasses

import pytest

from helpers.objectives import FEAT, OBS, A
from sarl.config import TrainConfig
from sarl.objectives.base import available_methods, make_objective


def test_registry_lists_every_method():
    assert available_methods() == ["drq", "cresp", "curl", "dbc", "sar"]
    assert make_objective("drq", {}, OBS, A, FEAT) is None


def test_unknown_option_names_the_valid_fields():
    try:
        make_objective("sar", {"num_thetas": 3}, OBS, A, FEAT)
    except ValueError as e:
        assert "num_thetas" in str(e) and "num_theta" in str(e)
    else:  # pragma: no cover
        raise AssertionError("unknown option accepted")


@pytest.mark.parametrize(
    "method, window", [("drq", 1), ("sar", 5), ("cresp", 5), ("curl", 1), ("dbc", 1)]
)  # fmt: skip
def test_replay_rules_between_fields_are_refused_before_a_run_starts(method, window):
    """Updates start after seed_steps agent steps and sample windows of T transitions (SAR and
    CRESP: seq_len 5) inside one episode, which a buffer of T + frame_stack slots can hold: the
    smallest such settings pass, one less is refused with what to set."""
    from sarl.objectives.base import validate_config

    ok = TrainConfig(method=method, seed_steps=window, replay_capacity=window + 3)
    assert validate_config(ok) == ok
    with pytest.raises(
        ValueError, match=f"seed_steps={window - 1} is too few for {method}.*seed_steps >= {window}"
    ):
        validate_config(dataclasses.replace(ok, seed_steps=window - 1))
    with pytest.raises(
        ValueError, match=f"replay_capacity={window + 2} is too small.*at least T \\+ frame_stack"
    ):
        validate_config(dataclasses.replace(ok, replay_capacity=window + 2))
    if window > 1:  # a shorter window fits fewer seed steps: the rule reads seq_len
        short = dataclasses.replace(ok, seed_steps=2, method_options={"seq_len": 2})
        assert validate_config(short) == short
        with pytest.raises(ValueError, match=f"seed_steps=1 is too few for {method}.*seed_steps >= 2"):
            validate_config(dataclasses.replace(short, seed_steps=1))


def test_the_characteristic_function_options_are_declared_once_for_sar_and_cresp():
    """SAR's and CRESP's shared options are CFOptions' fields, not redeclared copies: one type,
    default, range and doc each."""
    import dataclasses

    from sarl.objectives.cf import CFOptions
    from sarl.objectives.cresp import CRESPConfig
    from sarl.objectives.sar import SARConfig

    shared = CFOptions.__dataclass_fields__
    assert len(shared) == 10
    # Redeclared only where a variant picks the default (``None``: the variant's value).
    for cls, by_variant in ((SARConfig, {"head_select"}), (CRESPConfig, {"num_theta", "temperature"})):
        own = cls.__dataclass_fields__
        assert {name for name, f in shared.items() if own[name] is not f} == by_variant, cls
        assert all(own[name].default is None and "paper" in own[name].metadata for name in by_variant), cls
    assert dataclasses.asdict(SARConfig(num_theta=8))["num_theta"] == 8
    assert CRESPConfig(lr=1e-3).lr == 1e-3


def test_register_refuses_a_config_that_does_not_check_itself(monkeypatch):
    """What test_config.py once asserted of every registered method, register() checks at import:
    a Config that is not a Section (its options unchecked when built) is refused."""
    from dataclasses import dataclass

    from sarl.objectives import base

    monkeypatch.setattr(base, "_REGISTRY", dict(base._REGISTRY))

    class Plain(base.Objective):
        name = "plain"

        @dataclass(frozen=True)
        class Config:
            scale: float = 1.0

    with pytest.raises(TypeError, match="Plain.Config must be a dataclass extending sarl.config.Section"):
        base.register(Plain)
    assert "plain" not in base._REGISTRY


def test_a_method_is_one_file_the_registry_finds(tmp_path, monkeypatch):
    """A module beside the built-in objectives that registers an Objective is a method: listed,
    built, its options checked, with no other file naming it."""
    import sys

    import sarl.objectives as package
    from sarl.objectives import base

    (tmp_path / "toy.py").write_text(
        "from dataclasses import dataclass\n"
        "from sarl.config import Section, setting\n"
        "from sarl.objectives.base import Objective, register\n\n\n"
        "@register\nclass Toy(Objective):\n    name = 'toy'\n\n"
        "    @dataclass(frozen=True)\n    class Config(Section):\n"
        "        prefix = 'method_options.'\n        scale: float = setting(1.0, above=0.0)\n"
    )
    monkeypatch.setattr(package, "__path__", [*package.__path__, str(tmp_path)])
    monkeypatch.setattr(base, "_REGISTRY", dict(base._REGISTRY))
    monkeypatch.delitem(sys.modules, "sarl.objectives.toy", raising=False)
    try:
        assert "toy" in base.available_methods()
        toy = base.make_objective("toy", {"scale": 2.0}, (9, 8, 8), 1, 50)
        assert type(toy).__name__ == "Toy" and toy.cfg.scale == 2.0
        with pytest.raises(ValueError, match="unknown option.*'scal'.*did you mean 'scale'"):
            base.check_method_options("toy", {"scal": 2.0})
        with pytest.raises(
            ValueError, match=r"method_options.scale=0.0 is out of range: valid values lie in \(0.0"
        ):
            base.check_method_options("toy", {"scale": 0})
        with pytest.raises(ValueError, match="method_options.scale='big' must be a number"):
            base.check_method_options("toy", {"scale": "big"})
        # the reports list it after the paper's methods, which keep their order, colours and headline
        from sarl.report.plots import method_colors
        from sarl.report.tables import order_methods

        assert order_methods({"toy", "sar", "drq", "curl"}) == ["curl", "drq", "sar", "toy"]
        assert base.headline_method() == "sar"
        colors = method_colors(["toy", "sar"])
        assert colors["sar"] == method_colors(["sar"])["sar"] and colors["toy"] != colors["sar"]
    finally:
        sys.modules.pop("sarl.objectives.toy", None)
