"""Every option of the config tree composes and translates into valid distill() arguments."""

import itertools
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException

from torchrl_trees.envs import ENVS
from torchrl_trees.experiment import distill_kwargs

CONF = Path(__file__).resolve().parents[1] / "conf"


def options(group):
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


def test_groups_are_complete():
    assert options("env") == sorted(ENVS)
    assert options("sampler") == ["bb", "eps", "iter"]
    assert options("tree") == ["cart", "opct"]
    assert options("logger") == ["csv", "none", "tensorboard"]
    assert {"paper", "quick"} <= set(options("experiment"))


def test_every_combination_composes():
    with initialize_config_dir(str(CONF), version_base=None):
        for env, sampler, tree in itertools.product(options("env"), options("sampler"), options("tree")):
            cfg = compose("config", overrides=[f"env={env}", f"sampler={sampler}", f"tree={tree}"])
            kwargs = distill_kwargs(cfg)
            assert kwargs["env"] == env and kwargs["sampler"] == sampler and kwargs["tree"] == tree
            assert cfg.oracle.algorithm in {"ppo", "dqn", "td3", "sac"}
        for primary, logger_ in itertools.product(["config", "eps", "bb"], options("logger")):
            cfg = compose(primary, overrides=[f"logger={logger_}"])
            assert cfg.logger.backend == (None if logger_ == "none" else logger_)
            distill_kwargs(cfg)


def test_primary_configs_pick_their_sampler():
    with initialize_config_dir(str(CONF), version_base=None):
        assert compose("config").sampler.name == "iter"
        assert compose("eps").sampler.name == "eps"
        assert compose("bb").sampler.name == "bb"


def test_defaults_are_the_paper_protocol():
    with initialize_config_dir(str(CONF), version_base=None):
        k = distill_kwargs(compose("config"))
        paper = distill_kwargs(compose("config", overrides=["experiment=paper"]))
    assert paper.pop("final_episodes") == 0 and k.pop("final_episodes") == 100  # our one addition
    assert k == paper
    assert (k["n_base"], k["n_samp"], k["iterations"], k["n_trees"]) == (20000, 1000, 10, 10)
    assert (k["eval_episodes"], k["test_episodes"], k["depth"]) == (100, 100, 5)


@pytest.mark.parametrize("experiment", options("experiment"))
def test_every_experiment_preset_composes(experiment):
    with initialize_config_dir(str(CONF), version_base=None):
        cfg = compose("config", overrides=[f"experiment={experiment}"])
        distill_kwargs(cfg)


def test_unknown_group_option_lists_the_valid_ones():
    with initialize_config_dir(str(CONF), version_base=None):
        with pytest.raises(ConfigCompositionException, match="Available options"):
            compose("config", overrides=["sampler=dagger"])
        with pytest.raises(ConfigCompositionException, match="Available options"):
            compose("config", overrides=["env=pendulm"])


@pytest.mark.parametrize(("override", "match"), [("depth=0", "depth must be"),
                                                 ("eval_episodes=0", "eval_episodes must be"),
                                                 ("tree.n_trees=0", "n_trees must be")])
def test_bad_values_are_refused(override, match):
    with initialize_config_dir(str(CONF), version_base=None):
        cfg = compose("config", overrides=[override])
    with pytest.raises(ValueError, match=match):
        distill_kwargs(cfg)
