"""The search's episodes on EnvPool, the test on gymnasium (``search_backend``, #27).

Where the test steps gymnasium (LunarLander, the MuJoCo and Box2D control tasks), ``distill`` and
``direct.search`` run their selection, re-selection and refinement on EnvPool by default when it is
installed, and the test on gymnasium: every evaluation is spied on here, and the test's returns are
checked against gymnasium's own env in a plain loop.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict.nn import TensorDictModule

from torchrl_trees import direct, distillation, refine
from torchrl_trees._seeds import derive_seed
from torchrl_trees.collectors import IterOptions
from torchrl_trees.experiment import CONF_DIR
from torchrl_trees.experiment.config import distill_kwargs
from torchrl_trees.rollout import episode_seeds, search_backend

try:
    import envpool  # noqa: F401
    HAVE_ENVPOOL = True
except ImportError:
    HAVE_ENVPOOL = False


def test_search_backend_resolution():
    # the six torch envs keep their fused / torch runners; a named test backend is kept
    assert search_backend("auto", "auto", "cartpole") == "auto"
    assert search_backend("auto", "gym", "lunarlander") == "gym"
    assert search_backend("test", "auto", "lunarlander") == "auto"
    assert search_backend("gym", "auto", "cartpole") == "gym"
    assert search_backend("auto", "auto", "lunarlander") == ("envpool" if HAVE_ENVPOOL else "auto")
    assert search_backend("auto", "auto", "hopper") == ("envpool" if HAVE_ENVPOOL else "auto")
    with pytest.raises(ValueError, match="search_backend must be one of"):
        search_backend("bogus", "auto", "cartpole")


def test_distill_refuses_a_bad_search_backend_before_work():
    with pytest.raises(ValueError, match="search_backend"):
        distillation.DistillArguments("cartpole", search_backend="envpol")


def test_config_passes_search_backend_and_refuses_typos():
    with initialize_config_dir(str(CONF_DIR), version_base=None):
        assert distill_kwargs(compose("config", overrides=["env=lunarlander"]))["search_backend"] == "auto"
        cfg = compose("config", overrides=["env=lunarlander", "search_backend=test"])
        assert distill_kwargs(cfg)["search_backend"] == "test"
        with pytest.raises(ValueError, match="search_backend='envpol'"):
            distill_kwargs(compose("config", overrides=["env=lunarlander", "search_backend=envpol"]))


class Spy:
    """Wraps ``evaluate`` in the modules that call it; records (backend, seed) of every call."""

    def __init__(self, monkeypatch):
        self.calls: list[tuple[str, int]] = []
        real = distillation.evaluate

        def spy(policy, env, **kwargs):
            self.calls.append((kwargs.get("backend", "auto"), kwargs["seed"]))
            return real(policy, env, **kwargs)

        for module in (distillation, refine, direct):
            monkeypatch.setattr(module, "evaluate", spy)


def gym_returns(tree, action_spec, seed: int, episodes: int) -> np.ndarray:
    """The tree's returns on gymnasium's LunarLander-v3, one episode at a time (evaluate's seeds)."""
    env = gym.make("LunarLander-v3")
    out = []
    for s in episode_seeds(seed, episodes).tolist():
        obs, _ = env.reset(seed=int(s))
        total, done = 0.0, False
        while not done:
            with torch.no_grad():
                a = int(tree(torch.as_tensor(obs, dtype=torch.float32)[None]).argmax(-1)[0])
            obs, r, term, trunc, _ = env.step(a)
            total, done = total + float(r), term or trunc
        out.append(total)
    return np.asarray(out)


def lander_oracle() -> TensorDictModule:
    """gymnasium's heuristic lander as a TorchRL actor (an oracle that lands)."""
    from gymnasium.envs.box2d.lunar_lander import heuristic

    discrete = type("Env", (), {"unwrapped": type("U", (), {"continuous": False})})()

    def act(obs: torch.Tensor) -> torch.Tensor:
        return torch.tensor([int(heuristic(discrete, o)) for o in obs.numpy()])

    return TensorDictModule(act, in_keys=["observation"], out_keys=["action"])


@pytest.mark.skipif(not HAVE_ENVPOOL, reason="the envpool extra is not installed")
def test_distill_searches_on_envpool_and_tests_on_gymnasium(monkeypatch):
    pytest.importorskip("Box2D", reason="LunarLander needs gymnasium[box2d]")
    spy = Spy(monkeypatch)
    seed = 3
    result = distillation.distill(
        lander_oracle(), "lunarlander", sampler=IterOptions(n_base=600, n_samp=100, iterations=1), depth=1,
        n_trees=2, eval_episodes=2, test_episodes=3, final_episodes=2, seed=seed, progress=False,
        refine={"generations": 1, "population": 4, "episodes": 1, "final_episodes": 2, "restarts": False},
    )
    test_seed = derive_seed(seed, "test")
    tests = [b for b, s in spy.calls if s == test_seed]
    search = [b for b, s in spy.calls if s != test_seed]
    assert tests and set(tests) == {"auto"}  # the tree, the unrefined tree, the oracle: gymnasium
    assert search and set(search) == {"envpool"}  # selection, re-selection, every refinement episode
    assert result.config["search_backend"] == "envpool" and "backend" not in result.config
    assert result.refinement is not None and result.refinement.config["backend"] == "envpool"
    np.testing.assert_allclose(result.test_returns.double().numpy(),
                               gym_returns(result.tree, None, test_seed, 3), rtol=1e-5, atol=1e-3)


@pytest.mark.skipif(not HAVE_ENVPOOL, reason="the envpool extra is not installed")
def test_search_backend_test_keeps_every_episode_on_the_tests_backend(monkeypatch):
    pytest.importorskip("Box2D", reason="LunarLander needs gymnasium[box2d]")
    spy = Spy(monkeypatch)
    result = distillation.distill(
        lander_oracle(), "lunarlander", sampler=IterOptions(n_base=400, n_samp=50, iterations=0), depth=1,
        n_trees=2, eval_episodes=1, test_episodes=1, final_episodes=0, seed=0, progress=False,
        evaluate_oracle=False, search_backend="test")
    assert {b for b, _ in spy.calls} == {"auto"} and "search_backend" not in result.config


@pytest.mark.skipif(not HAVE_ENVPOOL, reason="the envpool extra is not installed")
def test_direct_searches_on_envpool_and_tests_on_gymnasium(monkeypatch):
    pytest.importorskip("Box2D", reason="LunarLander needs gymnasium[box2d]")
    spy = Spy(monkeypatch)
    seed = 1
    result = direct.search("lunarlander", depth=1, starts=1, generations=1, population=4, episodes=1,
                           init_episodes=1, final_episodes=2, test_episodes=2, seed=seed, progress=False)
    test_seed = derive_seed(seed, "test")
    assert {b for b, s in spy.calls if s == test_seed} == {"auto"}
    assert {b for b, s in spy.calls if s != test_seed} == {"envpool"}
    assert result.config["search_backend"] == "envpool"
    np.testing.assert_allclose(result.test_returns.double().numpy(),
                               gym_returns(result.tree, None, test_seed, 2), rtol=1e-5, atol=1e-3)

