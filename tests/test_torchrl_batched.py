"""The TorchRL runner's batch: a ``GymEnv`` (under row-wise transforms) as one batch gives the episodes of
stepping its copies one by one (the reference, ``TorchRLRunner(batched=False)``), float for float;
anything else falls back to the copies; the seeding of both is gymnasium's second episode after
``reset(seed=s[e])``, which is why a TorchRL env's returns differ from the registry name's."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from scipy import stats
from tensordict.nn import TensorDictModule
from torchrl.envs import (
    Compose,
    DoubleToFloat,
    GymEnv,
    GymWrapper,
    InitTracker,
    ObservationNorm,
    RewardScaling,
    RewardSum,
    StepCounter,
    TransformedEnv,
    VecNormV2,
)

from torchrl_trees import load_oracle
from torchrl_trees.envs import make_env, resolve_env
from torchrl_trees.rollout import TorchRLRunner, episode_seeds, evaluate, select_runner
from torchrl_trees.rollout.torchrl_env import _GymBatchEpisodes, _TorchRLEpisodes, why_not_batched


def _module(fn):
    return TensorDictModule(fn, in_keys=["observation"], out_keys=["action"])


class _Ensemble(torch.nn.Module):
    """Member ``t`` acts with ``obs @ weight[t]`` on rows ``[T, N, D]`` (argmax for discrete actions)."""

    def __init__(self, weight, discrete):
        super().__init__()
        self.weight, self.discrete = weight, discrete

    def forward(self, obs):
        out = torch.einsum("tnd,tdk->tnk", obs, self.weight)
        return out.argmax(-1) if self.discrete else out.clamp(-2, 2)


def _ensemble(weight, discrete):
    module = _module(_Ensemble(weight, discrete))
    module.ensemble_shape = torch.Size(weight.shape[:1])
    return module


def _pendulum_swing(obs):  # a weak swing-up: episodes of very different returns
    return (-2.0 * obs[..., 2:3] - 1.5 * obs[..., 1:2]).clamp(-2, 2)


def _cartpole_lean(obs):  # pushes towards the lean, blind to its rate: falls after 9-100 steps
    return (obs[..., 2] > 0).long()


def _nested():
    with warnings.catch_warnings():  # "Nested TransformedEnvs are automatically unwrapped by default"
        warnings.simplefilter("ignore", UserWarning)
        return TransformedEnv(TransformedEnv(GymEnv("Pendulum-v1"), StepCounter(max_steps=80)),
                              RewardScaling(loc=0.0, scale=0.1), auto_unwrap=False)


ENVS = {
    "pendulum-stepcounter": (lambda: TransformedEnv(GymEnv("Pendulum-v1"), StepCounter()), _pendulum_swing),
    "pendulum-stack": (lambda: TransformedEnv(GymEnv("Pendulum-v1"), Compose(
        StepCounter(max_steps=60), RewardScaling(loc=1.0, scale=0.5), RewardSum(), InitTracker(),
        ObservationNorm(loc=torch.tensor([0.0, 0.1, 0.0]), scale=torch.tensor([1.0, 2.0, 0.5]),
                        in_keys=["observation"]))), _pendulum_swing),
    "nested-stacks": (lambda: _nested(), _pendulum_swing),
    "cartpole-one-hot": (lambda: GymEnv("CartPole-v1"), _cartpole_lean),
    "cartpole-categorical": (lambda: GymEnv("CartPole-v1", categorical_action_encoding=True), _cartpole_lean),
    "gym-wrapper-of-a-made-env": (lambda: TransformedEnv(GymWrapper(gym.make("Acrobot-v1")), StepCounter(max_steps=90)),
                                  lambda obs: (obs[..., 5] > 0).long() * 2),
    "lunarlander-box2d": (lambda: TransformedEnv(GymEnv("LunarLanderContinuous-v3"),
                                                 Compose(DoubleToFloat(), StepCounter(max_steps=150))),
                          lambda obs: torch.stack((torch.where(obs[..., 3] < -0.2, 1.0, -1.0),
                                                   (-3 * obs[..., 4]).clamp(-1, 1)), -1)),
}


def _both(env, policy, episodes, seed):
    return [TorchRLRunner(batched=b).run(policy, env, episodes=episodes, seed=seed) for b in (False, True)]


@pytest.mark.parametrize("name", sorted(ENVS))
def test_the_batch_gives_the_episodes_of_the_copies_stepped_one_by_one(name):
    make, act = ENVS[name]
    env = resolve_env(make)
    assert why_not_batched(make()) is None
    one_by_one, batched = _both(env, _module(act), 12, 5)
    assert torch.equal(one_by_one.lengths, batched.lengths)
    assert torch.equal(one_by_one.returns, batched.returns)
    assert torch.equal(one_by_one.observations, batched.observations)
    assert torch.equal(one_by_one.episode, batched.episode)
    if name.startswith("cartpole") or name.startswith("lunar"):  # finished envs were masked while others ran
        assert one_by_one.lengths.min() < one_by_one.lengths.max()


def test_an_ensemble_on_a_torchrl_instance_batched_equals_one_by_one():
    env = resolve_env(GymEnv("CartPole-v1"))  # an instance: make_one deep-copies it
    weight = torch.randn(3, 4, 2, generator=torch.Generator().manual_seed(0))
    policy = _ensemble(weight, discrete=True)
    one_by_one, batched = _both(env, policy, 7, 2)
    assert batched.returns.shape == (3, 7)
    assert torch.equal(one_by_one.returns, batched.returns) and torch.equal(one_by_one.observations,
                                                                            batched.observations)


def test_evaluate_uses_the_batch_and_auto_still_picks_the_torchrl_runner(monkeypatch):
    env = resolve_env(lambda: TransformedEnv(GymEnv("Pendulum-v1"), StepCounter(max_steps=30)))
    assert select_runner("auto", None, env).name == "torchrl"
    opened = []
    start = TorchRLRunner.start

    def spy(self, *args, **kwargs):
        opened.append(stepper := start(self, *args, **kwargs))
        return stepper

    monkeypatch.setattr(TorchRLRunner, "start", spy)
    evaluate(_module(_pendulum_swing), env, episodes=3, seed=0, progress=False)
    assert [type(s) for s in opened] == [_GymBatchEpisodes]


@pytest.mark.parametrize(("make", "why"), [
    (lambda: TransformedEnv(GymEnv("Pendulum-v1"), VecNormV2(in_keys=["observation"])), "VecNormV2 is not known"),
    (lambda: TransformedEnv(GymEnv("Pendulum-v1"), Compose(StepCounter(), VecNormV2(in_keys=["observation"]))),
     "VecNormV2"),
    (lambda: GymEnv("Pendulum-v1", frame_skip=2), "frame_skip"),
    (lambda: TransformedEnv(make_env("pendulum"), StepCounter(max_steps=20)), "its base env is a PendulumTorchEnv"),
])
def test_what_cannot_be_batched_falls_back_to_the_copies_and_gives_their_episodes(make, why):
    assert why in why_not_batched(make())
    env = resolve_env(make)
    stepper = TorchRLRunner().start(env, 2, 2, 0)
    try:
        assert isinstance(stepper, _TorchRLEpisodes)
    finally:
        stepper.close()
    policy = _module(lambda obs: torch.full((*obs.shape[:-1], 1), 0.3))
    one_by_one, batched = _both(env, policy, 2, 0)
    assert torch.equal(one_by_one.returns, batched.returns)


def test_episode_e_is_gymnasiums_second_episode_after_reset_with_the_e_th_seed():
    """TorchRL's ``set_seed(s)`` resets a gymnasium env with ``seed=s``, ``reset()`` resets it again."""
    seed, episodes = 7, 4
    result = evaluate(_module(_pendulum_swing), GymEnv("Pendulum-v1"), episodes=episodes, seed=seed, progress=False)
    for e, s in enumerate(episode_seeds(seed, episodes).tolist()):
        g = gym.make("Pendulum-v1")
        first, _ = g.reset(seed=s)
        second, _ = g.reset()
        start = result.observations[(result.episode == e).nonzero()[0, 0]].numpy()
        assert np.array_equal(start, second) and not np.array_equal(start, first)
        total, obs, done = 0.0, second, False
        while not done:
            obs, reward, term, trunc, _ = g.step(_pendulum_swing(torch.as_tensor(obs)).numpy())
            total, done = total + float(np.float32(reward)), term or trunc  # TorchRL's rewards are float32
        assert result.returns[0, e].item() == pytest.approx(total, rel=1e-6)


def test_a_torchrl_env_and_the_registry_name_give_returns_of_one_distribution():
    """The user's report (-577.7 on the TorchRL env, -597.0 on the name): other episodes, same step
    limit, same distribution of returns."""
    oracle = load_oracle("pendulum")
    torchrl = evaluate(oracle, TransformedEnv(GymEnv("Pendulum-v1"), StepCounter()), episodes=200, seed=1,
                       record_observations=False, progress=False)
    name = evaluate(oracle, "pendulum", episodes=200, seed=1, record_observations=False, progress=False)
    assert (torchrl.lengths == 200).all() and (name.lengths == 200).all()
    assert stats.ks_2samp(torchrl.returns[0].numpy(), name.returns[0].numpy()).pvalue > 0.001
    assert stats.ttest_ind(torchrl.returns[0].numpy(), name.returns[0].numpy(), equal_var=False).pvalue > 0.001
