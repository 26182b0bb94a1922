"""The train_oracle config tree composes for every env and algorithm, and every key reaches a trainer."""

import importlib.util
import inspect
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from torchrl_trees.envs import ENVS
from torchrl_trees.oracles import load_checkpoint
from torchrl_trees.oracles.dqn import train_dqn
from torchrl_trees.oracles.offpolicy import train_offpolicy
from torchrl_trees.oracles.ppo import train_ppo

ROOT = Path(__file__).resolve().parents[2]
CONF = ROOT / "conf"
TRAINERS = {"ppo": train_ppo, "dqn": train_dqn, "sac": train_offpolicy, "td3": train_offpolicy}


def _script():
    spec = importlib.util.spec_from_file_location("train_oracle_script", ROOT / "examples" / "train_oracle.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _compose(overrides):
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        return compose(config_name="train_oracle", overrides=overrides)


def _accepted(algorithm):
    return set(inspect.signature(TRAINERS[algorithm]).parameters) - {"env", "algorithm"}


@pytest.mark.parametrize("name", sorted(ENVS))
def test_every_env_composes_with_its_default_algorithm(name):
    cfg = _compose([f"env={name}"])
    assert cfg.env.name == name
    algo = cfg.oracle.algorithm
    assert algo in (("ppo", "dqn") if ENVS[name].discrete else ("td3", "sac"))
    assert cfg.oracle.path is None
    hp = _script().hyperparameters(cfg)
    assert set(hp) <= _accepted(algo), set(hp) - _accepted(algo)


@pytest.mark.parametrize("algo", sorted(TRAINERS))
def test_every_algorithm_composes_with_every_compatible_env(algo):
    script = _script()
    for name, spec in ENVS.items():
        if spec.discrete != (algo in ("ppo", "dqn")):
            continue
        cfg = _compose([f"env={name}", f"oracle={algo}"])
        assert cfg.oracle.algorithm == algo
        hp = script.hyperparameters(cfg)
        assert set(hp) <= _accepted(algo), (name, set(hp) - _accepted(algo))


def test_precedence_oracle_then_env_then_command_line():
    script = _script()
    cfg = _compose(["env=acrobot", "oracle=dqn"])
    hp = script.hyperparameters(cfg)
    assert hp["lr"] == 6.3e-4  # env.dqn beats conf/oracle/dqn.yaml
    assert hp["total_frames"] == 100000  # env.dqn beats env.train
    cfg = _compose(["env=acrobot", "oracle=dqn", "env.dqn.lr=0.01"])
    assert script.hyperparameters(cfg)["lr"] == 0.01


def test_script_trains_benchmarks_and_writes_the_checkpoint(tmp_path):
    out = tmp_path / "cartpole.pt"
    cfg = _compose([
        "env=cartpole", "logger=none", "progress=false", f"out={out}", "benchmark_episodes=2",
        "env.train.total_frames=256", "env.train.eval_interval=256", "env.train.eval_episodes=1",
        "oracle.num_envs=2", "oracle.rollout_steps=128", "oracle.epochs=1",
    ])
    mean = _script().run(cfg)
    meta = load_checkpoint(out)["metadata"]
    assert meta["benchmark_episodes"] == 2 and meta["benchmark_return_mean"] == pytest.approx(mean)
    assert meta["config"]["total_frames"] == 256 and meta["config"]["algorithm"] == "ppo"
