import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_trees.collectors import (
    BoundingBox,
    BoundingBoxSampler,
    EpisodeSampler,
    IterativeSampler,
    label,
    make_dataset_buffer,
)
from torchrl_trees.envs import ENVS


def test_eps_samples_are_oracle_trajectories(pendulum_oracle):
    buffer = make_dataset_buffer(2000)
    sampler = EpisodeSampler(pendulum_oracle, "pendulum", n_samples=1500, num_envs=4, seed=3,
                             replay_buffer=buffer)
    data = torch.cat(list(sampler))
    assert data.shape == (1500,) and len(buffer) == 1500
    assert (data["iteration"] == 0).all()
    # the logged action is the oracle's action at the logged observation
    torch.testing.assert_close(data["action"], label(pendulum_oracle, data["observation"]))
    # consecutive samples of one episode follow gymnasium's Pendulum dynamics under that action
    env = gym.make("Pendulum-v1").unwrapped
    env.reset(seed=0)
    obs, act = data["observation"].numpy(), data["action"].numpy()
    ep, step = data["episode"].numpy(), data["step"].numpy()
    checked = 0
    for i in range(len(data)):
        nxt = np.flatnonzero((ep == ep[i]) & (step == step[i] + 1))
        if len(nxt) == 0:
            continue
        env.state = np.array([math.atan2(obs[i, 1], obs[i, 0]), obs[i, 2]], dtype=np.float64)
        expected, *_ = env.step(act[i])
        np.testing.assert_allclose(obs[nxt[0]], expected, atol=2e-4)
        checked += 1
    assert checked > 1400
    # episodes start at the reset distribution: |theta| <= pi, |omega| <= 1
    first = obs[step == 0]
    assert len(first) >= 4 and (np.abs(first[:, 2]) <= 1.0 + 1e-6).all()
    assert step.max() == ENVS["pendulum"].max_episode_steps - 1


def test_eps_discrete_labels_are_indices(cartpole_oracle):
    data = EpisodeSampler(cartpole_oracle, "cartpole", n_samples=300, num_envs=3).collect()
    assert data["action"].dtype == torch.int64 and data["action"].shape == (300,)
    assert torch.equal(data["action"], label(cartpole_oracle, data["observation"]))


def numpy_box(obs: np.ndarray, low_bound, high_bound, pairs, f=1.5):
    """Independent reference for BB's box (the paper's step 1-2) with numpy percentiles."""
    q75, q25 = np.percentile(obs, 75, axis=0), np.percentile(obs, 25, axis=0)
    low = np.maximum(obs.min(0) - f * (q75 - q25), low_bound)
    high = np.minimum(obs.max(0) + f * (q75 - q25), high_bound)
    angles = np.stack([np.arctan2(obs[:, s], obs[:, c]) for c, s in pairs], -1)
    a75, a25 = np.percentile(angles, 75, axis=0), np.percentile(angles, 25, axis=0)
    a_low = np.maximum(angles.min(0) - f * (a75 - a25), -np.pi)
    a_high = np.minimum(angles.max(0) + f * (a75 - a25), np.pi)
    return low, high, a_low, a_high


def test_bb_box_and_samples(pendulum_oracle):
    spec = ENVS["pendulum"]
    sampler = BoundingBoxSampler(pendulum_oracle, "pendulum", n_samples=5000, bound_samples=1000,
                                 seed=1, batch_size=2000)
    batches = list(sampler)
    assert [b.numel() for b in batches] == [2000, 2000, 1000]
    data = torch.cat(batches)
    visited = EpisodeSampler(pendulum_oracle, "pendulum", n_samples=1000, seed=1).collect()
    low, high, a_low, a_high = numpy_box(visited["observation"].double().numpy(), spec.observation_low,
                                         spec.observation_high, spec.angle_pairs)
    box = sampler.box
    np.testing.assert_allclose(box.low[2].item(), low[2], rtol=1e-5)
    np.testing.assert_allclose(box.high[2].item(), high[2], rtol=1e-5)
    np.testing.assert_allclose(box.angle_low.numpy(), a_low, rtol=1e-5)
    np.testing.assert_allclose(box.angle_high.numpy(), a_high, rtol=1e-5)
    obs = data["observation"].double()
    # every sample is a consistent observation inside the box
    torch.testing.assert_close(obs[:, 0] ** 2 + obs[:, 1] ** 2, torch.ones(5000, dtype=obs.dtype))
    assert (obs[:, 2] >= low[2] - 1e-5).all() and (obs[:, 2] <= high[2] + 1e-5).all()
    assert box.contains(data["observation"]).all()
    # uniform: the omega coordinate fills its interval evenly (each decile ~10%)
    deciles = torch.histc(obs[:, 2].float(), bins=10, min=float(low[2]), max=float(high[2])) / 5000
    assert (deciles - 0.1).abs().max() < 0.03
    torch.testing.assert_close(data["action"], label(pendulum_oracle, data["observation"]))
    assert sampler.oracle_queries == 1000 + 5000


def test_bb_box_is_clipped_to_env_bounds():
    spec = ENVS["mountaincar"]
    obs = torch.tensor([[-1.19, -0.069], [0.59, 0.069], [0.0, 0.0], [-0.5, 0.01]])
    box = BoundingBox.from_observations(obs, "mountaincar")
    torch.testing.assert_close(box.low, torch.tensor(spec.observation_low))
    torch.testing.assert_close(box.high, torch.tensor(spec.observation_high))


def test_iter_sampler_draws_from_the_pool_without_replacement(pendulum_oracle):
    pool = torch.randn(500, 3)
    sampler = IterativeSampler(pendulum_oracle, n_samp=200, seed=0)
    with pytest.raises(RuntimeError, match="update_policy"):
        next(iter(sampler))
    sampler.update_policy(pendulum_oracle, pool, iteration=4)
    batch = next(iter(sampler))
    assert batch.numel() == 200 and (batch["iteration"] == 4).all()
    rows = {tuple(r) for r in batch["observation"].tolist()}
    assert len(rows) == 200 and rows <= {tuple(r) for r in pool.tolist()}
    torch.testing.assert_close(batch["action"], label(pendulum_oracle, batch["observation"]))


def test_iter_sampler_takes_the_whole_pool_when_it_is_smaller_than_n_samp_and_warns_once(
        pendulum_oracle, caplog):
    sampler = IterativeSampler(pendulum_oracle, n_samp=200, seed=0)
    with caplog.at_level("WARNING", logger="torchrl_trees.collectors.iterative"):
        for iteration, size in ((1, 500), (2, 120), (3, 80)):
            sampler.update_policy(pendulum_oracle, torch.randn(size, 3), iteration=iteration)
            assert next(iter(sampler)).numel() == min(size, 200)
    (record,) = [r for r in caplog.records if "n_samp" in r.getMessage()]
    message = record.getMessage()
    assert "visited 120 states, fewer than n_samp=200" in message and "Raise eval_episodes" in message
    assert "adds 120 samples, not 200, for iteration 2" in message


def test_iter_sampler_only_disagreements(cartpole_oracle):
    class Always(torch.nn.Module):
        def forward(self, td):
            td["action"] = torch.zeros(td.batch_size, dtype=torch.long)
            return td

    pool = torch.randn(1000, 4)
    sampler = IterativeSampler(cartpole_oracle, n_samp=400, only_disagreements=True, seed=0)
    sampler.update_policy(Always(), pool, iteration=1)
    batch = next(iter(sampler))
    assert 100 < batch.numel() < 300  # about half of the oracle's actions are "push right"
    assert (batch["action"] == 1).all()  # exactly the disagreements with the always-left tree


def test_label_chunks_match_one_call(cartpole_oracle):
    obs = torch.randn(1000, 4)
    td = TensorDict(observation=obs, batch_size=[1000])
    assert torch.equal(label(cartpole_oracle, obs, chunk=7), cartpole_oracle(td)["action"])


def test_the_collector_contract_holds(cartpole_oracle):
    eps = EpisodeSampler(cartpole_oracle, "cartpole", n_samples=1200, num_envs=2, seed=0)
    bb = BoundingBoxSampler(cartpole_oracle, "cartpole", n_samples=250, batch_size=100, seed=0)
    assert (len(eps), len(bb)) == (2, 3)  # TorchRL's ceil(total_frames / frames_per_batch) batches
    assert [b.numel() for b in eps] == [1000, 200] and [b.numel() for b in bb] == [100, 100, 50]
    # set_seed seeds the next pass; the same seed gives the same pass
    first = eps.collect()
    eps.set_seed(1)
    other = eps.collect()
    eps.set_seed(0)
    assert not torch.equal(first["observation"], other["observation"])
    assert torch.equal(first["observation"], eps.collect()["observation"])
    box = bb.box.low.clone()
    bb.set_seed(1)  # its box too comes from the new seed's oracle episodes
    assert bb.box is None and bb.collect().numel() == 250 and not torch.equal(bb.box.low, box)
    # state_dict holds what the next pass depends on: ITER's next choice included
    pool = torch.randn(500, 4)
    it = IterativeSampler(cartpole_oracle, n_samp=20, seed=0)
    it.update_policy(cartpole_oracle, pool, iteration=1)
    next(iter(it))
    state = it.state_dict()
    expected = next(iter(it))["observation"]
    it.load_state_dict(state)
    assert torch.equal(next(iter(it))["observation"], expected)
    with pytest.raises(RuntimeError, match="Non-terminating"):
        len(it)
    with pytest.raises(TypeError, match="endless"):
        it.collect()
    # update_policy_weights_ loads new oracle weights in place; shutdown holds nothing to release
    from torchrl_trees.oracles import oracle_actor

    oracle = oracle_actor(torch.nn.Linear(4, 2), "cartpole")
    sampler = EpisodeSampler(oracle, "cartpole", n_samples=10)
    new = oracle_actor(torch.nn.Linear(4, 2), "cartpole")
    sampler.update_policy_weights_(new)
    assert torch.equal(oracle.module[0].weight, new.module[0].weight)
    sampler.update_policy_weights_()  # nothing to do: the sampler calls the oracle module itself
    sampler.shutdown()
