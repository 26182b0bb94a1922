"""The train_oracle config tree composes for every env and algorithm into valid training options.

(tests/oracles/test_training.py runs the script: every option reaches the training code.)
"""

import pytest
import train_oracle_script  # before the examples/ modules: it puts examples/ on sys.path
from train_oracle_utils import ALGORITHMS, TRAIN_DEFAULTS, hyperparameters

from torchrl_trees.envs import ENVS
from torchrl_trees.experiment import CONF_DIR

compose_config = train_oracle_script.compose_config

CONF = CONF_DIR

DISCRETE, CONTINUOUS = ("ppo", "dqn"), ("td3", "sac")


def _options(algo):
    """What an algorithm accepts: its conf/oracle/<algo>.yaml (minus the keys other jobs use) + env.train."""
    cfg = compose_config([f"oracle={algo}", "env=cartpole" if algo in DISCRETE else "env=pendulum"])
    return set(cfg.oracle) - {"algorithm", "path"} | set(TRAIN_DEFAULTS)


def test_every_algorithm_has_its_config():
    assert set(ALGORITHMS) == set(DISCRETE + CONTINUOUS)
    # sb3: import a trained agent; none: no oracle (distillation's oracle=none, a direct search)
    assert {p.stem for p in (CONF / "oracle").glob("*.yaml")} == set(ALGORITHMS) | {"sb3", "none"}


@pytest.mark.parametrize("name", sorted(ENVS))
def test_every_env_composes_with_its_default_algorithm(name):
    cfg = compose_config([f"env={name}"])
    assert cfg.env.name == name
    algo = cfg.oracle.algorithm
    assert algo in (DISCRETE if ENVS[name].discrete else CONTINUOUS)
    assert cfg.oracle.path is None
    hp = hyperparameters(cfg)
    assert set(hp) == _options(algo)
    assert hp["total_frames"] > 0 and hp["eval_interval"] > 0


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_every_algorithm_composes_with_every_compatible_env(algo):
    for name, spec in ENVS.items():
        overrides = [f"env={name}", f"oracle={algo}"]
        if spec.discrete != (algo in DISCRETE):
            with pytest.raises(ValueError, match="actions: use oracle="):
                hyperparameters(compose_config(overrides))
            continue
        cfg = compose_config(overrides)
        assert cfg.oracle.algorithm == algo
        assert set(hyperparameters(cfg)) == _options(algo), name


def test_precedence_oracle_then_env_then_command_line():
    hp = hyperparameters(compose_config(["env=acrobot", "oracle=dqn"]))
    assert hp["lr"] == 6.3e-4  # env.dqn beats conf/oracle/dqn.yaml
    assert hp["total_frames"] == 100000  # env.dqn beats env.train
    assert hp["shaping"] is None and hp["shaping_scale"] == 5.0  # env.dqn, then env.train
    assert hp["eval_episodes"] == 50 and hp["hidden"] == (256, 256)
    assert hyperparameters(compose_config(["env=acrobot", "oracle=dqn", "env.dqn.lr=0.01"]))["lr"] == 0.01
    assert hyperparameters(compose_config(["env=cartpole", "oracle.lr=0.02"]))["lr"] == 0.02
    assert hyperparameters(compose_config(["env=cartpole"]))["shaping_scale"] == 1.0  # the default


def test_the_run_options_compose():
    cfg = compose_config(["env=cartpole", "backend=gym", "logger=csv", "ship=true", "seed=4"])
    assert (cfg.backend, cfg.logger.backend, cfg.ship, cfg.seed) == ("gym", "csv", True, 4)
    for logger in ("none", "tensorboard"):
        assert compose_config([f"logger={logger}"]).logger.backend == (None if logger == "none" else logger)
