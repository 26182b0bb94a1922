"""Distilling on envs outside the registry: the Python API and the Hydra ``env=custom`` job."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest
import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs import GymEnv, StepCounter, TransformedEnv

from torchrl_trees import distill
from torchrl_trees.collectors import BBOptions, EpsOptions, IterOptions
from torchrl_trees.collectors.box import BoundingBoxSampler
from torchrl_trees.collectors.episodes import EpisodeSampler
from torchrl_trees.experiment import CONF_DIR, one_line
from torchrl_trees.oracles import from_sb3, load_oracle

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "tests" / "data"
QUICK = dict(depth=2, n_trees=2, eval_episodes=2, test_episodes=2, final_episodes=0, progress=False)


def test_lunarlander_continuous_by_id_with_a_two_dimensional_box_action():
    """A tiny linear "oracle" with 2 actions: the regression tree's leaves hold the 2-vector. The id
    is the registry's lunarlander_continuous (#25), run as gymnasium makes it."""
    torch.manual_seed(0)
    oracle = TensorDictModule(nn.Sequential(nn.Linear(8, 2), nn.Tanh()), in_keys=["observation"],
                              out_keys=["action"])
    result = distill(oracle, "LunarLanderContinuous-v3", sampler=EpsOptions(n_samples=400),
                     evaluate_oracle=True, **QUICK)
    assert result.tree.leaf_value.shape[-1] == 2 and result.tree.n_features == 8
    assert result.dataset["action"].shape == (400, 2)
    summary = result.summary()
    assert summary["env"] == "lunarlander_continuous" and summary["reward_threshold"] == 200.0
    assert summary["solved"] == (summary["test_return_mean"] >= 200.0)
    assert summary["config"]["env"] == "lunarlander_continuous"


def test_transformed_torchrl_env_without_threshold_reports_no_solved():
    env = TransformedEnv(GymEnv("Pendulum-v1"), StepCounter(max_steps=50))
    oracle = load_oracle("pendulum", env=env)
    result = distill(oracle, env, sampler=IterOptions(n_base=300, n_samp=50, iterations=1), **QUICK)
    summary = result.summary()
    assert summary["solved"] is None and summary["reward_threshold"] is None
    assert set(result.dataset["iteration"].tolist()) == {0, 1}
    # the tree returned is tested on 50-step episodes: pendulum rewards are in [-16.3, 0]
    assert -16.3 * 50 <= summary["test_return_mean"] <= 0
    summary["wall_time"]["total"] = 1.0
    assert "threshold n/a" in one_line(summary)


def test_samplers_on_a_one_hot_env_store_index_labels():
    env = GymEnv("CartPole-v1")  # one-hot actions; the plain registry oracle writes indices
    data = EpisodeSampler(load_oracle("cartpole"), env, n_samples=300, seed=0).collect()
    assert data["action"].shape == (300,) and data["action"].dtype == torch.int64
    assert data["observation"].shape == (300, 4)
    # one oracle episode of 500 steps was cut at the budget: steps 0..299 of one episode
    assert data["step"].tolist() == list(range(300))
    box = BoundingBoxSampler(load_oracle("cartpole", env=env), env, n_samples=200, seed=0)
    labels = box.collect()["action"]
    assert labels.shape == (200,) and set(labels.tolist()) <= {0, 1}
    assert bool((box.box.high > box.box.low).all())


def test_bb_on_a_gymnasium_instance():
    result = distill(from_sb3(DATA / "a2c_cartpole.zip", env="CartPole-v0"), gym.make("CartPole-v0"),
                     sampler=BBOptions(n_samples=300), **QUICK)
    assert result.summary()["reward_threshold"] == 195.0


def test_unsupported_env_is_refused_before_the_oracle_is_called():
    class Spaces(gym.Env):
        observation_space = gym.spaces.Box(-1, 1, (3,))
        action_space = gym.spaces.MultiDiscrete([2, 2])

    def never(obs):
        raise AssertionError("the oracle was called")

    oracle = TensorDictModule(never, in_keys=["observation"], out_keys=["action"])
    with pytest.raises(ValueError, match="unsupported action space MultiDiscrete"):
        distill(oracle, gym.wrappers.TimeLimit(Spaces(), 10), **QUICK)


def _job(tmp_path, *overrides):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    out = subprocess.run(
        [sys.executable, str(REPO / "examples" / "iter.py"), "experiment=quick", "logger=none",
         f"hydra.run.dir={tmp_path}", *overrides],
        capture_output=True, text=True, env=env, timeout=600, cwd=REPO,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout.strip().splitlines()[-1], json.loads((tmp_path / "summary.json").read_text())


def test_hydra_custom_env_with_an_sb3_oracle(tmp_path):
    line, summary = _job(tmp_path, "env=custom", "env.id=CartPole-v0", "env.reward_threshold=150",
                         "oracle=sb3", f"oracle.path={DATA / 'a2c_cartpole.zip'}")
    assert summary["env"] == "CartPole-v0" and summary["reward_threshold"] == 150.0
    assert summary["config"]["env_spec"]["max_episode_steps"] == 200
    assert summary["solved"] == (summary["test_return_mean"] >= 150.0)
    assert line.startswith("CartPole-v0 ITER+OPCT depth 5") and "threshold 150" in line


def test_hydra_custom_env_run_directory_and_pt_oracle(tmp_path):
    from hydra import compose, initialize_config_dir

    from torchrl_trees.experiment.config import distill_kwargs, load_oracle_from_config

    with initialize_config_dir(str(CONF_DIR), version_base=None):
        cfg = compose("config", overrides=["env=custom", "env.id=ALE/Fake-v5"])
        assert cfg.env.name == "ALE_Fake-v5"
        cfg = compose("config", overrides=["env=custom", "env.id=CartPole-v0",
                                           f"oracle.path={REPO / 'torchrl_trees/oracles/zoo/cartpole.pt'}"])
        assert distill_kwargs(cfg)["env"].spec.name == "CartPole-v0"
        oracle = load_oracle_from_config(cfg)
        assert oracle.oracle_info["env"] == "cartpole"
        cfg = compose("config", overrides=["env=custom", "env.id=CartPole-v0"])
        with pytest.raises(Exception, match="path"):
            load_oracle_from_config(cfg)


def test_hydra_custom_env_of_a_registry_id_keeps_its_threshold():
    from hydra import compose, initialize_config_dir

    from torchrl_trees.experiment.config import distill_kwargs

    with initialize_config_dir(str(CONF_DIR), version_base=None):
        cfg = compose("config", overrides=["env=custom", "env.id=CartPole-v1", "env.reward_threshold=400"])
        env = distill_kwargs(cfg)["env"]  # resolved once, as asked: not the registry's name (475)
        assert (env.kind, env.spec.name, env.spec.reward_threshold) == ("registry", "cartpole", 400.0)
        assert distill_kwargs(compose("config", overrides=["env=cartpole"]))["env"] == "cartpole"
