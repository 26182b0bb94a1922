"""examples/train_oracle.py: tiny runs of every algorithm keep their pinned weights and record what they
measured; the benchmark and the zoo step; the training-only reward shaping against its equations."""

import math
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
import train_oracle_script  # before the examples/ modules: it puts examples/ on sys.path
import train_oracle_utils
from tensordict import TensorDict
from train_oracle_shaping import SHAPINGS, shape_reward

from torchrl_trees.envs import ENVS
from torchrl_trees.oracles import OracleNet, load_checkpoint, load_oracle, save_checkpoint

EXAMPLES = train_oracle_script.EXAMPLES
compose_config, load_script = train_oracle_script.compose_config, train_oracle_script.load_script

ROOT = Path(__file__).resolve().parents[2]


def _gym_returns(actor, name, seeds):
    """Reference: one plain gymnasium episode per seed, the actor called on one observation at a time."""
    spec, returns = ENVS[name], []
    for seed in seeds:
        env = gym.make(spec.gym_id)
        obs, _ = env.reset(seed=int(seed))
        total, done = 0.0, False
        while not done:
            with torch.no_grad():
                action = actor(TensorDict(observation=torch.as_tensor(obs, dtype=torch.float32)))["action"]
            obs, r, term, trunc, _ = env.step(int(action) if spec.discrete else action.numpy())
            total, done = total + float(r), term or trunc
        returns.append(total)
    return np.array(returns)


def _episode_seeds(seed, episodes):  # torchrl_trees.rollout.evaluate's gym seeds
    return np.random.SeedSequence(seed).generate_state(episodes)


class _ReadRecorder(dict):
    """A dict that remembers which keys were read with ``[]``."""

    def __init__(self, *args):
        super().__init__(*args)
        self.read = set()

    def __getitem__(self, key):
        self.read.add(key)
        return super().__getitem__(key)


# --- every algorithm: fixed seeds keep giving the same oracle --------------------------------------
# tests/data/pinned_oracles.pt holds the weights these tiny runs gave; regenerate it (only when a
# change of the trained weights is intended) with `python tests/oracles/test_training.py`.

PINNED_PATH = ROOT / "tests" / "data" / "pinned_oracles.pt"
PIN_COMMON = ["logger=none", "progress=false", "benchmark_episodes=0", "seed=3",
              "env.train.eval_interval=1000000", "env.train.eval_episodes=1"]
PIN_CASES = {
    "ppo_cartpole": ["env=cartpole", "oracle=ppo", "env.train.total_frames=2048", "oracle.num_envs=4",
                     "oracle.rollout_steps=128", "oracle.epochs=2", "oracle.minibatches=4",
                     "oracle.init_random_frames=64", "oracle.hidden=[16,16]"],
    "dqn_cartpole": ["env=cartpole", "oracle=dqn", "env.train.total_frames=600", "oracle.num_envs=2",
                     "oracle.init_random_frames=128", "oracle.batch_size=32", "oracle.hidden=[16]",
                     "oracle.target_update=10"],
    "td3_mountaincar_continuous": ["env=mountaincar_continuous", "oracle=td3",
                                   "env.train.total_frames=400", "oracle.num_envs=2",
                                   "oracle.frames_per_batch=50", "oracle.utd=0.5",
                                   "oracle.init_random_frames=100", "oracle.batch_size=32",
                                   "oracle.hidden=[16]"],
    "sac_pendulum": ["env=pendulum", "oracle=sac", "env.train.total_frames=400", "oracle.num_envs=2",
                     "oracle.frames_per_batch=50", "oracle.utd=0.5", "oracle.init_random_frames=100",
                     "oracle.batch_size=32", "oracle.hidden=[16]"],
}
PIN_FRAMES = {"ppo_cartpole": 2048, "dqn_cartpole": 608, "td3_mountaincar_continuous": 400,
              "sac_pendulum": 400}


def _pinned_run(name, directory, recorder=None):
    path = Path(directory) / f"{name}.pt"
    script = load_script()
    if recorder is not None:
        script.hyperparameters = lambda cfg: recorder.setdefault("hp", _ReadRecorder(
            train_oracle_utils.hyperparameters(cfg)))
    best = script.main(compose_config([*PIN_COMMON, *PIN_CASES[name], f"out={path}"]))
    return path, best


@pytest.mark.cpu_sensitive
@pytest.mark.parametrize("name", sorted(PIN_CASES))
def test_tiny_run_gives_the_pinned_weights_and_records_its_evaluation(name, tmp_path):
    recorder = {}
    path, best = _pinned_run(name, tmp_path, recorder)
    ckpt = load_checkpoint(path)
    pinned = torch.load(PINNED_PATH, weights_only=True)
    assert set(pinned) == set(PIN_CASES) and set(ckpt["state_dict"]) == set(pinned[name])
    for key, expected in pinned[name].items():
        # identical code gives identical floats; the tolerance only absorbs library-level rounding
        torch.testing.assert_close(ckpt["state_dict"][key], expected, rtol=1e-5, atol=1e-6,
                                   msg=f"{name}.{key}")
    algorithm, env = name.split("_", 1)
    meta = ckpt["metadata"]
    assert (ckpt["algorithm"], ckpt["env"], meta["frames"]) == (algorithm, env, PIN_FRAMES[name])
    assert meta["config"]["algorithm"] == algorithm and meta["config"]["seed"] == 3
    # the recorded evaluation is what plain gymnasium episodes with the recorded seed give
    actor = load_oracle(path, env=env)
    expected = _gym_returns(actor, env, _episode_seeds(meta["eval_seed"], meta["eval_episodes"]))
    assert meta["eval_return_mean"] == pytest.approx(expected.mean()) == pytest.approx(best)
    # every option of conf/oracle/<algo>.yaml and env.train reaches the training code
    hp = recorder["hp"]
    assert hp.read == set(hp), f"options never read: {sorted(set(hp) - hp.read)}"


@pytest.mark.parametrize(
    "overrides, match",
    [
        (["env=cartpole", "oracle=sac"], "discrete actions"),
        (["env=pendulum", "oracle=dqn"], "continuous actions"),
        (["env=pendulum", "oracle.algorithm=a2c"], "unknown algorithm"),
        (["env=cartpole", "+env.ppo.learning_rate=1.0"], r"learning_rate.*conf/oracle/ppo.yaml"),
        (["env=cartpole", "env.train.shaping=nope"], "unknown shaping"),
        (["env=pendulum", "oracle.num_envs=3"], "multiple of num_envs"),
    ],
)
def test_bad_requests_fail_before_training(overrides, match, tmp_path):
    with pytest.raises(ValueError, match=match):
        load_script().main(compose_config([*overrides, "logger=none", f"out={tmp_path / 'c.pt'}"]))
    assert not (tmp_path / "c.pt").exists()


def test_the_documented_command_trains_benchmarks_and_logs(tmp_path):
    out = tmp_path / "cartpole.pt"
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / "train_oracle.py"), "env=cartpole", "logger=csv", "progress=false",
         f"out={out}", f"log_dir={tmp_path / 'logs'}", "benchmark_episodes=2", "env.train.total_frames=256",
         "env.train.eval_interval=256", "env.train.eval_episodes=1", "oracle.num_envs=2",
         "oracle.rollout_steps=128", "oracle.epochs=1", f"hydra.run.dir={tmp_path / 'run'}"],
        cwd=tmp_path, env=dict(os.environ, PYTHONWARNINGS="ignore", OMP_NUM_THREADS="1"),
        capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    ckpt = load_checkpoint(out)
    meta = ckpt["metadata"]
    assert meta["benchmark_episodes"] == 2 and meta["benchmark_seed"] == 1_000_000
    assert meta["config"]["total_frames"] == 256 and meta["config"]["algorithm"] == "ppo"
    expected = _gym_returns(load_oracle(out), "cartpole", _episode_seeds(1_000_000, 2))
    assert meta["benchmark_return_mean"] == pytest.approx(expected.mean())
    assert meta["wall_time_s"] >= meta["wall_time_to_best_s"]
    assert list((tmp_path / "logs").rglob("eval/return_mean.csv"))
    assert not list(tmp_path.rglob("*.tmp"))


@pytest.mark.slow
def test_ppo_learns_cartpole(tmp_path):
    best = load_script().main(compose_config([
        "env=cartpole", "logger=none", "progress=false", "benchmark_episodes=0", "seed=1",
        f"out={tmp_path / 'c.pt'}", "env.train.total_frames=30720", "env.train.eval_interval=10240",
        "env.train.eval_episodes=5"]))
    assert best > 150  # a random policy scores ~22


def test_benchmark_then_ship_only_above_the_minimum(tmp_path, monkeypatch):
    utils = train_oracle_utils
    torch.manual_seed(0)
    path = save_checkpoint(tmp_path / "c.pt", OracleNet(4, 2, hidden=(4,)), env="cartpole",
                           algorithm="ppo", metadata={"wall_time_s": 1.0})
    monkeypatch.setattr(utils, "zoo_path", lambda env: tmp_path / "zoo" / f"{env}.pt")
    (tmp_path / "zoo").mkdir()
    with pytest.raises(ValueError, match="not benchmarked"):
        utils.ship_checkpoint(path)
    weights = load_checkpoint(path)["state_dict"]
    meta = utils.benchmark_checkpoint(path, episodes=3, seed=99, wall_time_s=5.0)
    expected = _gym_returns(load_oracle(path), "cartpole", _episode_seeds(99, 3))
    assert meta["benchmark_return_mean"] == pytest.approx(expected.mean())
    assert meta["benchmark_return_std"] == pytest.approx(expected.std(ddof=1))
    assert meta["wall_time_s"] == 5.0 and meta["wall_time_to_best_s"] == 1.0
    after = load_checkpoint(path)
    assert after["metadata"]["benchmark_episodes"] == 3
    assert all(torch.equal(after["state_dict"][k], v) for k, v in weights.items())
    with pytest.raises(ValueError, match="below the minimum 495"):  # a random net does not balance
        utils.ship_checkpoint(path)
    assert not (tmp_path / "zoo" / "cartpole.pt").exists()
    assert utils.ship_checkpoint(path, force=True).read_bytes() == path.read_bytes()


# --- training-only reward shaping --------------------------------------------------------------------

def test_energy_shaping_matches_the_potential_equation():
    obs = torch.tensor([[-0.5, 0.0], [0.3, 0.02]])
    nxt = torch.tensor([[-0.49, 0.01], [0.5, 0.03]])
    td = TensorDict(
        {"observation": obs,
         "next": {"observation": nxt, "reward": torch.tensor([[-1.0], [-1.0]]),
                  "terminated": torch.tensor([[False], [True]])}},
        batch_size=[2],
    )
    shape_reward(td, "mountaincar_energy", gamma=0.9, scale=10.0)

    def phi(x, v):  # mechanical energy / its valley-to-goal range, written out by hand
        return (0.5 * v * v + 0.0025 / 3 * math.sin(3 * x)) / 0.00167

    e0 = -1 + 10 * (0.9 * phi(-0.49, 0.01) - phi(-0.5, 0.0))
    e1 = -1 + 10 * (0.9 * 0.0 - phi(0.3, 0.02))  # terminal next state: potential 0
    torch.testing.assert_close(td["next", "reward"].squeeze(-1), torch.tensor([e0, e1]))
    assert set(SHAPINGS) == {"mountaincar_energy", "swingup_energy", "acrobot_height"}
    with pytest.raises(ValueError, match="unknown shaping"):
        shape_reward(td, "nope", gamma=0.9)


def test_swingup_shaping_potential_peaks_upright_at_rest():
    # obs (x, x_dot, cos, sin, theta_dot): energy / (m g l) = cos + (2/3)(l/g) theta_dot^2, l=0.6
    phi = SHAPINGS["swingup_energy"]
    obs = torch.tensor([[0, 0, 1.0, 0, 0.0], [0, 0, -1.0, 0, 0.0], [0, 0, 1.0, 0, 3.0]])
    expected = torch.tensor([0.0, -2.0, -(2 / 3) * (0.6 / 9.82) * 9.0])
    torch.testing.assert_close(phi(obs), expected)


def test_acrobot_potential_is_the_tip_height():
    phi = SHAPINGS["acrobot_height"]
    t1, t2 = torch.tensor([0.0, math.pi, 0.3]), torch.tensor([0.0, 0.0, -1.1])
    obs = torch.stack([t1.cos(), t1.sin(), t2.cos(), t2.sin(), t1 * 0, t1 * 0], -1)
    torch.testing.assert_close(phi(obs), -t1.cos() - (t1 + t2).cos())


if __name__ == "__main__":  # regenerate tests/data/pinned_oracles.pt
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        pins = {name: load_checkpoint(_pinned_run(name, tmp)[0])["state_dict"] for name in PIN_CASES}
    torch.save(pins, PINNED_PATH)
    print(f"wrote {PINNED_PATH}")
