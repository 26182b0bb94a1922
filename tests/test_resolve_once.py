"""An env is resolved once, at the entry point, and every step after runs on the resolved env.

Counted in one ``distill`` (cartpole, ITER, two iterations, final re-selection): resolutions that
do work (``resolve_env`` of anything but an already resolved env) and batched torch envs built.
Before, the same run resolved 1 time (2 with ``refine=``: the unrefined test resolved the env's
*name* again, which crashed for any env outside the registry) and built 8 envs (14): one more per
action spec read. Now: 1 resolution, and envs are built only to step episodes (the fused kernel's
initial states are drawn without one): 2, or, without the kernel, one per evaluation: 7 (12).
"""

from __future__ import annotations

import collections

import pytest
from gymnasium.envs.classic_control import CartPoleEnv

from torchrl_trees import distill
from torchrl_trees.collectors import IterOptions
from torchrl_trees.envs import ResolvedEnv, factory, resolve_env
from torchrl_trees.envs.batched import BatchedEnv
from torchrl_trees.native import rollout as _fused
from torchrl_trees.oracles import load_oracle

QUICK = dict(sampler=IterOptions(n_base=500, n_samp=100, iterations=2), depth=2, n_trees=2, eval_episodes=2,
             test_episodes=2, final_episodes=2, progress=False)
REFINE = {"generations": 2, "episodes": 2, "final_episodes": 2}
KERNEL = _fused.load() is not None


@pytest.fixture
def counts(monkeypatch):
    """``counts["resolve"]``: resolutions that do work; ``counts["built"]``: batched torch envs built."""
    counts = collections.Counter()
    for leaf in ("_registry", "_resolve_gym", "_resolve_torchrl"):  # every resolution ends in one
        original = getattr(factory, leaf)

        def counted(*args, _original=original, **kwargs):
            counts["resolve"] += 1
            return _original(*args, **kwargs)

        monkeypatch.setattr(factory, leaf, counted)
    init = BatchedEnv.__init__

    def built(self, *args, **kwargs):
        counts["built"] += 1
        init(self, *args, **kwargs)

    monkeypatch.setattr(BatchedEnv, "__init__", built)
    return counts


@pytest.fixture(scope="module")
def oracle():
    return load_oracle("cartpole")


@pytest.mark.parametrize(("refine", "envs_built"), [(None, 2 if KERNEL else 7), (REFINE, 2 if KERNEL else 12)])
def test_one_distill_resolves_once_and_builds_envs_only_to_run_episodes(oracle, counts, refine, envs_built):
    distill(oracle, "cartpole", refine=refine, **QUICK)
    assert counts["resolve"] == 1  # before: 1 (2 with refine=)
    assert counts["built"] <= envs_built  # before: 8 (14 with refine=), then 7 (12)


def test_a_resolved_env_is_passed_on_not_resolved_again(oracle, counts):
    env = resolve_env("cartpole")
    counts.clear()
    assert resolve_env(env) is env
    distill(oracle, env, **QUICK)
    assert counts["resolve"] == 0


def test_the_action_spec_is_read_once_and_from_the_spec_for_the_registry(counts):
    env = resolve_env("pendulum")
    spec = env.action_spec
    assert env.action_spec is spec and counts["built"] == 0
    assert spec == factory.make_env("pendulum").action_spec


def test_overrides_on_a_resolved_env_are_refused_not_ignored():
    env = resolve_env("cartpole")
    with pytest.raises(ValueError, match="already resolved"):
        resolve_env(env, reward_threshold=400)


def test_a_custom_env_with_a_step_limit_distils_and_refines(oracle, counts):
    """The regression: the unrefined test got the env's name and raised ``KeyError: unknown
    environment 'CartPoleEnv'`` after the whole distillation and refinement."""
    env = resolve_env(CartPoleEnv, max_episode_steps=200)
    assert isinstance(env, ResolvedEnv) and env.kind == "gym"
    counts.clear()
    result = distill(oracle, env, refine=REFINE, **dict(QUICK, sampler=IterOptions(n_base=300, n_samp=50,
                                                                                     iterations=1)))
    summary = result.summary()
    assert counts["resolve"] == 0
    assert summary["env"] == "CartPoleEnv" and summary["config"]["env_spec"]["max_episode_steps"] == 200
    assert summary["unrefined_test_return"] is not None and summary["refine"] is not None
    assert 0 < summary["test_return_mean"] <= 200
