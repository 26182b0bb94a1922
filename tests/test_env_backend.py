"""``env_backend`` / ``backend=``: one switch reaches every evaluation of a run, and null changes nothing."""


import pytest
from hydra import compose, initialize_config_dir
from omegaconf import open_dict

from torchrl_trees import distillation, refine
from torchrl_trees.collectors import IterOptions
from torchrl_trees.experiment import CONF_DIR, config_hash, distill_kwargs
from torchrl_trees.oracles import load_oracle

CONF = CONF_DIR


def test_env_backend_config_key_defaults_to_auto_and_keeps_the_hash():
    with initialize_config_dir(str(CONF), version_base=None):
        cfg = compose("config", overrides=["experiment=quick"])
        assert cfg.env_backend is None and distill_kwargs(cfg)["backend"] == "auto"
        with open_dict(cfg):
            del cfg["env_backend"]  # the config as it was before the key existed
        assert config_hash(compose("config", overrides=["experiment=quick"])) == config_hash(cfg)
        gym = compose("config", overrides=["experiment=quick", "env_backend=gym"])
        assert distill_kwargs(gym)["backend"] == "gym" and config_hash(gym) != config_hash(cfg)
        with pytest.raises(ValueError, match="env_backend='bullet': backend must be one of"):
            distill_kwargs(compose("config", overrides=["experiment=quick", "env_backend=bullet"]))


def test_distill_and_its_refinement_evaluate_on_the_given_backend(monkeypatch):
    seen = []

    def spy(module):
        evaluate = module.evaluate

        def wrapped(*args, **kwargs):
            seen.append((module.__name__, kwargs.get("backend", "auto")))
            return evaluate(*args, **kwargs)

        monkeypatch.setattr(module, "evaluate", wrapped)

    spy(distillation)
    spy(refine)
    result = distillation.distill(
        load_oracle("cartpole"), "cartpole", depth=1, n_trees=2, backend="gym",
        sampler=IterOptions(n_base=500, n_samp=100, iterations=1), eval_episodes=2, test_episodes=2,
        final_episodes=2, progress=False, refine={"generations": 1, "episodes": 2, "final_episodes": 2},
    )
    modules = {m for m, _ in seen}
    assert modules == {"torchrl_trees.distillation", "torchrl_trees.refine"}
    assert all(b == "gym" for _, b in seen) and len(seen) >= 6
    assert result.config["backend"] == "gym"


def test_backend_fused_runs_the_trees_in_c_and_the_oracle_on_the_torch_env(monkeypatch):
    seen = []
    evaluate = distillation.evaluate

    def wrapped(policy, *args, **kwargs):
        seen.append((type(policy).__name__, kwargs.get("backend", "auto")))
        return evaluate(policy, *args, **kwargs)

    monkeypatch.setattr(distillation, "evaluate", wrapped)
    kwargs = dict(depth=1, n_trees=2, sampler=IterOptions(n_base=500, n_samp=100, iterations=1),
                  eval_episodes=3, test_episodes=4, progress=False)
    fused = distillation.distill(load_oracle("cartpole"), "cartpole", backend="fused", **kwargs)
    assert ("TreePolicy", "fused") in seen
    assert [b for name, b in seen if name != "TreePolicy"] == ["torch"]  # the oracle's test episodes
    torch_run = distillation.distill(load_oracle("cartpole"), "cartpole", backend="torch", **kwargs)
    # CartPole's fused episodes are the torch env's, bit for bit: the same run
    assert fused.test_returns.tolist() == torch_run.test_returns.tolist()
    assert fused.oracle_returns.tolist() == torch_run.oracle_returns.tolist()


def test_backend_fused_on_an_env_without_a_kernel_is_refused_before_any_work(monkeypatch):
    def no_fit(*args, **kwargs):
        raise AssertionError("fitted before refusing the backend")

    monkeypatch.setitem(distillation.TREE_KINDS, "opct", no_fit)
    with pytest.raises(ValueError, match="lunarlander has no fused kernel, use backend='auto'"):
        distillation.distill(load_oracle("lunarlander"), "lunarlander", backend="fused", progress=False)
    with initialize_config_dir(str(CONF), version_base=None):
        cfg = compose("config", overrides=["experiment=quick", "env=lunarlander", "env_backend=fused"])
        with pytest.raises(ValueError, match="no fused kernel"):
            distill_kwargs(cfg)
