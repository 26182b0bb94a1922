"""Training smoke tests (tiny budgets) for every algorithm, reproducibility, and argument checks."""

import importlib.util
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict

from torchrl_trees.oracles import episode_returns, load_checkpoint, load_oracle, train_oracle

ROOT = Path(__file__).resolve().parents[2]


def _script():
    sys.path.insert(0, str(ROOT / "examples"))
    spec = importlib.util.spec_from_file_location("train_oracle_script", ROOT / "examples" / "train_oracle.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _compose(overrides):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        return compose(config_name="train_oracle", overrides=overrides)

TINY = {
    "ppo": ("cartpole", {"total_frames": 512, "num_envs": 2, "rollout_steps": 128, "epochs": 1,
                         "minibatches": 2, "init_random_frames": 64}),
    "dqn": ("cartpole", {"total_frames": 400, "num_envs": 2, "frames_per_batch": 16,
                         "init_random_frames": 128, "batch_size": 32, "hidden": (16,)}),
    "sac": ("pendulum", {"total_frames": 300, "num_envs": 2, "frames_per_batch": 50, "utd": 0.2,
                         "init_random_frames": 100, "batch_size": 32, "hidden": (16,)}),
    "td3": ("mountaincar_continuous", {"total_frames": 300, "num_envs": 2, "frames_per_batch": 50,
                                       "utd": 0.2, "init_random_frames": 100, "batch_size": 32,
                                       "hidden": (16,), "shaping": "mountaincar_energy"}),
}


@pytest.mark.parametrize("algorithm", sorted(TINY))
def test_tiny_training_writes_a_loadable_best_checkpoint(algorithm, tmp_path):
    env, hp = TINY[algorithm]
    out = tmp_path / f"{env}.pt"
    res = train_oracle(env, algorithm, eval_interval=10**9, eval_episodes=1, out_path=out,
                       progress=False, seed=3, config={"note": "tiny"}, **hp)
    assert res.path == out and out.is_file()
    assert res.frames >= hp["total_frames"] - hp.get("frames_per_batch", 256)
    assert len(res.history) == 1  # the final evaluation
    ckpt = load_checkpoint(out)
    assert ckpt["algorithm"] == algorithm and ckpt["env"] == env
    assert ckpt["metadata"]["eval_return_mean"] == pytest.approx(res.best_return)
    assert ckpt["metadata"]["config"] == {"note": "tiny"}
    actor = load_oracle(out, env=env)
    obs = torch.zeros(4, ckpt["architecture"]["obs_dim"])
    assert actor(TensorDict(observation=obs, batch_size=[4]))["action"].shape[0] == 4


def test_same_seed_same_oracle(tmp_path):
    env, hp = TINY["dqn"]
    states = []
    for run in range(2):
        train_oracle(env, "dqn", eval_interval=10**9, eval_episodes=1, out_path=tmp_path / f"{run}.pt",
                     progress=False, seed=11, **hp)
        states.append(load_checkpoint(tmp_path / f"{run}.pt")["state_dict"])
    for key in states[0]:
        assert torch.equal(states[0][key], states[1][key]), key


@pytest.mark.parametrize(
    "env, algorithm, kwargs, error, match",
    [
        ("cartpole", "sac", {}, ValueError, "discrete actions"),
        ("pendulum", "dqn", {}, ValueError, "continuous actions"),
        ("pendulum", "a2c", {}, ValueError, "unknown algorithm"),
        ("cartpole", "ppo", {"learning_rate": 1.0}, TypeError, "conf/oracle/ppo.yaml"),
    ],
)
def test_bad_requests_fail_early(env, algorithm, kwargs, error, match):
    with pytest.raises(error, match=match):
        train_oracle(env, algorithm, **kwargs)


@pytest.mark.slow
def test_ppo_learns_cartpole(tmp_path):
    res = train_oracle("cartpole", "ppo", total_frames=30_720, eval_interval=10_240, eval_episodes=5,
                       out_path=tmp_path / "c.pt", progress=False, seed=1)
    assert res.best_return > 150  # a random policy scores ~22


def test_benchmark_then_ship_only_above_the_minimum(tmp_path, monkeypatch):
    from torchrl_trees.oracles import (
        OracleNet,
        benchmark_checkpoint,
        save_checkpoint,
        ship_checkpoint,
    )
    from torchrl_trees.oracles import train as train_mod

    torch.manual_seed(0)
    path = save_checkpoint(tmp_path / "c.pt", OracleNet(4, 2, hidden=(4,)), env="cartpole",
                           algorithm="ppo", metadata={"wall_time_s": 1.0})
    monkeypatch.setattr(train_mod, "zoo_path", lambda env: tmp_path / "zoo" / f"{env}.pt")
    (tmp_path / "zoo").mkdir()
    with pytest.raises(ValueError, match="not benchmarked"):
        ship_checkpoint(path)
    meta = benchmark_checkpoint(path, episodes=3, seed=99, wall_time_s=5.0)
    expected = episode_returns(load_oracle(path), "cartpole", 3, seed=99)
    assert meta["benchmark_return_mean"] == pytest.approx(float(expected.mean()))
    assert meta["wall_time_s"] == 5.0 and meta["wall_time_to_best_s"] == 1.0
    assert load_checkpoint(path)["metadata"]["benchmark_episodes"] == 3
    with pytest.raises(ValueError, match="below the minimum 495"):  # a random net does not balance
        ship_checkpoint(path)
    assert not (tmp_path / "zoo" / "cartpole.pt").exists()
    assert ship_checkpoint(path, force=True).read_bytes() == path.read_bytes()


# --- Fixed seeds keep giving the same oracle -------------------------------------------------------
# tests/data/pinned_oracles.pt holds the weights these tiny runs gave; regenerate (only when a change
# of the trained weights is intended) with `python tests/oracles/test_training.py`.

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


def _pinned_run(name, directory) -> dict:
    path = Path(directory) / f"{name}.pt"
    _script().main(_compose([*PIN_COMMON, *PIN_CASES[name], f"out={path}"]))
    return load_checkpoint(path)["state_dict"]


@pytest.mark.parametrize("name", sorted(PIN_CASES))
def test_same_config_and_seed_give_the_pinned_weights(name, tmp_path):
    pinned = torch.load(PINNED_PATH, weights_only=True)
    assert set(pinned) == set(PIN_CASES)
    got = _pinned_run(name, tmp_path)
    assert set(got) == set(pinned[name])
    for key, expected in pinned[name].items():
        # identical code gives identical floats; the tolerance only absorbs library-level rounding
        torch.testing.assert_close(got[key], expected, rtol=1e-5, atol=1e-6, msg=f"{name}.{key}")


if __name__ == "__main__":  # regenerate tests/data/pinned_oracles.pt
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        pins = {name: _pinned_run(name, tmp) for name in PIN_CASES}
    torch.save(pins, PINNED_PATH)
    print(f"wrote {PINNED_PATH}")
