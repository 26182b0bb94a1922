"""Every option of the config tree composes and translates into valid distill() arguments."""

import itertools

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException

from torchrl_trees.collectors import BBOptions, EpsOptions, IterOptions
from torchrl_trees.distillation import MAX_DEPTH
from torchrl_trees.envs import ENVS
from torchrl_trees.experiment import CONF_DIR, config_hash, distill_kwargs

CONF = CONF_DIR


def options(group):
    # env=custom (any gymnasium id, env.id required) is tested in tests/test_custom_env.py
    return sorted(p.stem for p in (CONF / group).glob("*.yaml") if (group, p.stem) != ("env", "custom"))


def test_groups_are_complete():
    assert options("env") == sorted(ENVS)
    assert options("sampler") == ["bb", "eps", "iter"]
    assert options("tree") == ["cart", "linear", "opct"]
    assert options("logger") == ["csv", "none", "tensorboard"]
    assert {"paper", "quick"} <= set(options("experiment"))


def test_every_combination_composes():
    with initialize_config_dir(str(CONF), version_base=None):
        for env, sampler, tree in itertools.product(options("env"), options("sampler"), options("tree")):
            cfg = compose("config", overrides=[f"env={env}", f"sampler={sampler}", f"tree={tree}"])
            if tree == "linear" and ENVS[env].discrete:  # linear leaves compute continuous actions
                with pytest.raises(ValueError, match="linear leaves"):
                    distill_kwargs(cfg)
                continue
            kwargs = distill_kwargs(cfg)
            assert kwargs["env"] == env and kwargs["sampler"].name == sampler and kwargs["tree"] == tree
            assert cfg.oracle.algorithm in {"ppo", "dqn", "td3", "sac"}
        for primary, logger_ in itertools.product(["config", "eps", "bb"], options("logger")):
            cfg = compose(primary, overrides=[f"logger={logger_}"])
            assert cfg.logger.backend == (None if logger_ == "none" else logger_)
            distill_kwargs(cfg)


def test_sampler_groups_hold_exactly_their_options_fields():
    import dataclasses

    from torchrl_trees.collectors import SAMPLER_OPTIONS

    with initialize_config_dir(str(CONF), version_base=None):
        for name, cls in SAMPLER_OPTIONS.items():
            group = compose("config", overrides=[f"sampler={name}"]).sampler
            assert group.name == name == cls.name
            assert set(group) - {"name"} == {f.name for f in dataclasses.fields(cls)}
            # the group's values are the class defaults: Python and Hydra users get the same run
            assert distill_kwargs(compose("config", overrides=[f"sampler={name}"]))["sampler"] == cls()
        # a key no sampler knows is refused, one of another sampler (as experiment=quick sets) is not
        cfg = compose("config", overrides=["+sampler.n_sampels=5"])
        with pytest.raises(ValueError, match=r"unknown option.* n_sampels for sampler 'iter'"):
            distill_kwargs(cfg)
        cfg = compose("config", overrides=["experiment=quick"])
        assert "n_samples" in cfg.sampler and distill_kwargs(cfg)["sampler"] == IterOptions(2000, 200, 2)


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
    assert k["sampler"] == IterOptions(n_base=20000, n_samp=1000, iterations=10, only_disagreements=False)
    assert (k["n_trees"], k["eval_episodes"], k["test_episodes"], k["depth"]) == (10, 100, 100, 5)
    with initialize_config_dir(str(CONF), version_base=None):
        assert distill_kwargs(compose("eps"))["sampler"] == EpsOptions(n_samples=30000)
        assert distill_kwargs(compose("bb"))["sampler"] == BBOptions(n_samples=30000, iqr_factor=1.5)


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


@pytest.mark.parametrize(("overrides", "match"), [
    (["depth=0"], "depth must be an integer >= 1"),
    ([f"depth={MAX_DEPTH + 8}"], f"depth must be an integer <= {MAX_DEPTH}, got {MAX_DEPTH + 8}: "),
    (["depth=2.5"], "depth must be an integer >= 1, got 2.5"),
    (["seed=1.5"], "seed must be an integer, got 1.5"),
    (["seed=abc"], "seed must be an integer, got 'abc'"),
    (["eval_episodes=0"], "eval_episodes must be"),
    (["test_episodes=-3"], "test_episodes must be"),
    (["final_episodes=-1"], "final_episodes must be an integer >= 0"),
    (["tree.n_trees=0"], "n_trees must be"),
    (["num_threads=0"], "num_threads must be"),
    (["evaluate_oracle=maybe"], "evaluate_oracle must be true or false"),
    (["sampler.n_base=0"], "n_base must be an integer >= 1"),
    (["sampler.n_samp=1e3"], "n_samp must be an integer >= 1, got 1000.0"),
    (["sampler.iterations=-1"], "iterations must be an integer >= 0"),
    (["sampler.only_disagreements=1"], "only_disagreements must be true or false"),
    (["sampler=eps", "sampler.n_samples=0"], "n_samples must be an integer >= 1"),
    (["sampler=bb", "sampler.iqr_factor=nan"], "iqr_factor must be a finite number, got nan"),
    (["sampler=bb", "sampler.iqr_factor=inf"], "iqr_factor must be a finite number"),
    (["sampler=bb", "sampler.iqr_factor=-1"], "iqr_factor must be >= 0"),
])
def test_bad_values_are_refused_by_name(overrides, match):
    with initialize_config_dir(str(CONF), version_base=None):
        cfg = compose("config", overrides=overrides)
    with pytest.raises(ValueError, match=match):
        distill_kwargs(cfg)


def test_config_hash_covers_the_result_and_nothing_else():
    with initialize_config_dir(str(CONF), version_base=None):
        def h(*overrides):
            return config_hash(compose("config", overrides=["experiment=quick", *overrides]))

        base = h()
        assert len(base) == 8 and int(base, 16) >= 0
        assert h() == base  # deterministic
        # what can change the result changes the hash ...
        changed = [h("tree.n_trees=3"), h("seed=1"), h("depth=4"), h("env=cartpole"), h("sampler=bb"),
                   h("+tree.params.C=5"), h("test_episodes=5"), h("evaluate_oracle=true"),
                   h("oracle.path=x.pt"), h("sampler.n_samp=100")]
        assert base not in changed and len(set(changed)) == len(changed)
        # ... where the run logs, what it shows and its threads do not
        assert h("logger=csv") == h("logger=none") == h("progress=true") == h("num_threads=2") == base
        assert h("+tree.params.kernel_threads=2") == base  # threaded fits are bit-identical
        # the same values reached through a preset or through overrides are the same config
        assert config_hash(compose("config", overrides=["experiment=paper"])) == config_hash(
            compose("config", overrides=["final_episodes=0"]))
        # an optional step left at null (refine: null) is not part of the hash: adding one keeps
        # every earlier run's directory, and its resume
        assert h("+future_option=null") == base and h("refine=null") == base
        assert h("+refine.generations=3") != base
        # a grid job is the same run as the plain run of its point (a grid can resume plain runs)
        point = ["env=pendulum", "depth=2", "seed=1", "sampler=iter", "tree=opct"]
        assert config_hash(compose("config", overrides=["experiment=paper_grid", *point])) == config_hash(
            compose("config", overrides=point))


def test_custom_env_names_reach_the_env_and_null_names_keep_earlier_hashes():
    from omegaconf import OmegaConf

    from torchrl_trees.experiment.config import env_from_config, result_config

    custom = ["env=custom", "env.id=CartPole-v0", "oracle.path=x.zip"]
    with initialize_config_dir(str(CONF), version_base=None):
        plain = compose("config", overrides=custom)
        named = compose("config", overrides=[*custom, "env.feature_names=[x,v,theta,omega]",
                                             "env.action_names=[push left,push right]"])
        bad = compose("config", overrides=[*custom, "env.feature_names=[x,x,theta,omega]"])
    # a config from before the keys existed: the same hash (relaunches find their run directories)
    before = OmegaConf.create(OmegaConf.to_container(plain))
    del before.env.feature_names, before.env.action_names
    assert config_hash(plain) == config_hash(before) and config_hash(named) != config_hash(plain)
    assert "feature_names" not in result_config(plain)["env"]
    spec = env_from_config(named).spec
    assert spec.observation_names == ("x", "v", "theta", "omega")
    assert spec.action_names == ("push left", "push right")
    with pytest.raises(ValueError, match="distinct"):
        env_from_config(bad)
