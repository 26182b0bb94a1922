"""``torchrl_trees.rollout``: which runner ``auto`` picks, why a named backend refuses, one seed rule."""

import re
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule

from torchrl_trees import ObliqueTree, TreePolicy, make_env, rollout
from torchrl_trees.envs import ENVS
from torchrl_trees.native import rollout as _fused
from torchrl_trees.rollout import (
    AUTO,
    check_backend,
    episode_seeds,
    episodes_backend,
    evaluate,
    select_runner,
)

PUSH = TensorDictModule(lambda obs: torch.zeros(obs.shape[:-1], dtype=torch.int64),
                        in_keys=["observation"], out_keys=["action"])
KERNEL = _fused.load() is not None


def _tree(name: str) -> TreePolicy:
    spec = ENVS[name]
    env = make_env(name, backend="gym" if name == "lunarlander" else "auto")
    leaves = torch.eye(spec.n_actions)[[0, spec.n_actions - 1]]
    return TreePolicy(ObliqueTree(torch.ones(1, spec.observation_dim), torch.zeros(1), leaves), env)


def _torchrl_env():
    from torchrl.envs import GymEnv

    return GymEnv("CartPole-v1")


@pytest.mark.parametrize(("policy", "env", "runner"), [
    pytest.param(_tree("cartpole"), "cartpole", "fused" if KERNEL else "torch", id="tree-cartpole"),
    pytest.param(PUSH, "cartpole", "torch", id="oracle-cartpole"),
    pytest.param(_tree("lunarlander"), "lunarlander", "gym", id="tree-lunarlander"),
    pytest.param(PUSH, "lunarlander", "gym", id="oracle-lunarlander"),
    pytest.param(PUSH, "CartPole-v0", "gym", id="gym-id-outside-the-registry"),
    pytest.param(PUSH, lambda: gym.make("CartPole-v1"), "gym", id="gym-factory"),
    pytest.param(PUSH, _torchrl_env, "torchrl", id="torchrl-env"),
])
def test_auto_picks_the_first_runner_that_supports_the_pair(policy, env, runner):
    assert select_runner("auto", policy, env).name == runner
    assert [r.name for r in AUTO] == ["fused", "torch", "gym", "torchrl"]


def test_auto_passes_over_fused_off_the_cpu_and_without_the_kernel_warning_once(monkeypatch):
    tree = _tree("cartpole")
    assert select_runner("auto", tree, "cartpole", device="meta").name == "torch"
    monkeypatch.setattr(_fused, "_loaded", lambda: (None, "no C compiler found"))
    _fused.warn_unavailable.cache_clear()
    try:
        with pytest.warns(RuntimeWarning, match="no C compiler found"):
            assert select_runner("auto", tree, "cartpole").name == "torch"
        assert select_runner("auto", PUSH, "cartpole").name == "torch"  # no kernel needed, none built
        with pytest.raises(RuntimeError, match=r"backend='fused': the compiled rollout kernel is unavailable"):
            select_runner("fused", tree, "cartpole")
    finally:
        _fused.warn_unavailable.cache_clear()


@pytest.mark.parametrize(("backend", "policy", "env", "message"), [
    ("bullet", PUSH, "cartpole", r"backend must be one of \('auto', 'torch', 'fused', 'gym', 'envpool'\)"),
    ("gym", PUSH, lambda: gym.make("CartPole-v1"), "is not a registry env: .* backend must be 'auto', got 'gym'"),
    ("torch", PUSH, _torchrl_env, "backend must be 'auto', got 'torch'"),
    ("torch", PUSH, "lunarlander", r"'lunarlander' has no pure-torch implementation; use backend='gym'"),
    ("fused", _tree("lunarlander"), "lunarlander", "lunarlander has no fused kernel, use backend='auto'"),
    ("fused", PUSH, "cartpole",
     r"backend='fused' runs a TreePolicy .* here the policy is a TensorDictModule.*Use backend='auto' or 'torch'"),
    ("fused", _tree("acrobot"), "cartpole", r"the tree reads 6 features; cartpole observes 4"),
])
def test_a_named_backend_that_cannot_run_says_why_and_what_to_use(backend, policy, env, message):
    with pytest.raises(ValueError, match=message):
        select_runner(backend, policy, env)
    with pytest.raises(ValueError, match=message):
        evaluate(policy, env, episodes=1, seed=0, backend=backend, progress=False)
    if backend != "fused" or "no fused kernel" in message:  # the env alone decides: refused up front
        with pytest.raises(ValueError, match=message):
            check_backend(backend, env)


def test_fused_refuses_a_device_other_than_the_cpu():
    with pytest.raises(ValueError, match=r"here device='meta'; the kernel runs on the CPU"):
        select_runner("fused", _tree("cartpole"), "cartpole", device="meta")


def test_envpool_refuses_the_envs_it_lacks_and_says_how_to_install_it(monkeypatch):
    pytest.importorskip("envpool")
    with pytest.raises(ValueError, match=r"EnvPool has no 'CartPoleSwingUp-v1' \(cartpole_swingup\)"):
        check_backend("envpool", "cartpole_swingup")
    assert select_runner("envpool", PUSH, "lunarlander").name == "envpool"
    monkeypatch.setitem(sys.modules, "envpool", None)  # as if it were not installed
    with pytest.raises(ImportError, match="pip install"):
        check_backend("envpool", "lunarlander")


def test_fused_episodes_of_a_policy_it_cannot_run_are_the_torch_runners():
    assert episodes_backend("fused", PUSH, "cartpole") == "torch"
    assert episodes_backend("fused", _tree("cartpole"), "cartpole") == "fused"
    assert [episodes_backend(b, PUSH, "cartpole") for b in ("auto", "torch", "gym")] == ["auto", "torch", "gym"]
    if KERNEL:  # the same episodes: CartPole's fused kernel computes the torch env's floats
        tree = _tree("cartpole")
        fused = evaluate(tree, "cartpole", episodes=6, seed=4, backend="fused", progress=False)
        torch_ = evaluate(tree, "cartpole", episodes=6, seed=4, backend="torch", progress=False)
        assert torch.equal(fused.returns, torch_.returns) and torch.equal(fused.observations, torch_.observations)


def test_episode_e_of_the_gym_runner_starts_from_reset_with_the_e_th_episode_seed():
    seed, episodes = 11, 5
    seeds = episode_seeds(seed, episodes)
    assert seeds.tolist() == np.random.SeedSequence(seed).generate_state(episodes).tolist()
    result = evaluate(PUSH, "lunarlander", episodes=episodes, seed=seed, backend="gym", progress=False)
    for e, s in enumerate(seeds.tolist()):
        env = gym.make(ENVS["lunarlander"].gym_id)
        obs, _ = env.reset(seed=s)
        first = result.observations[(result.episode == e).nonzero()[0, 0]]
        assert np.array_equal(first.numpy(), obs)
        total, done = 0.0, False
        while not done:
            obs, reward, term, trunc, _ = env.step(0)
            total, done = total + reward, term or trunc
        assert result.returns[0, e].item() == total


def test_episode_seeds_is_the_only_seed_rule_in_the_rollout_package():
    package = Path(rollout.__file__).parent
    derive = re.compile(r"SeedSequence|generate_state")
    users = {p.name for p in package.glob("*.py") if derive.search(p.read_text())}
    assert users == {"runner.py"}
