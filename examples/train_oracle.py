"""Train an oracle with TorchRL, benchmark it on 100 unseen episodes, optionally ship it to the zoo.

    python examples/train_oracle.py env=pendulum                  # the env's default algorithm
    python examples/train_oracle.py env=cartpole oracle=dqn seed=1
    python examples/train_oracle.py env=cartpole env.train.total_frames=20000 oracle.lr=1e-3
    python examples/train_oracle.py env=pendulum ship=true        # copy to torchrl_trees/oracles/zoo/

Every option is documented in conf/train_oracle.yaml, conf/oracle/<algo>.yaml and conf/env/<env>.yaml
(``--cfg job`` prints the composed config).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import hydra
import torch
from hydra.utils import to_absolute_path
from omegaconf import DictConfig, OmegaConf

from torchrl_trees.oracles.train import (
    MIN_RETURNS,
    benchmark_checkpoint,
    ship_checkpoint,
    train_oracle,
)

log = logging.getLogger("train_oracle")


def hyperparameters(cfg: DictConfig) -> dict:
    """oracle/<algo>.yaml < env.train < env.<algo>, as plain values (``algorithm``/``path`` dropped)."""
    algo = cfg.oracle.algorithm
    hp = OmegaConf.to_container(cfg.oracle, resolve=True)
    hp.pop("algorithm"), hp.pop("path", None)
    for key in ("train", algo):
        if cfg.env.get(key) is not None:
            hp.update(OmegaConf.to_container(cfg.env[key], resolve=True))
    return hp


def run(cfg: DictConfig) -> float:
    """Train, benchmark and (with ``ship=true``) ship one oracle; return its benchmark mean."""
    torch.set_num_threads(int(cfg.num_threads))
    env, algo = cfg.env.name, cfg.oracle.algorithm
    hp = hyperparameters(cfg)
    out = Path(to_absolute_path(cfg.out or f"runs/oracles/{env}_{algo}_s{cfg.seed}.pt"))
    tb, backend = None, cfg.logger.backend
    exp_name = f"{env}_{algo}_s{cfg.seed}_{time.strftime('%Y%m%d-%H%M%S')}"
    if backend == "tensorboard":
        from torchrl.record.loggers import TensorboardLogger

        tb = TensorboardLogger(exp_name, log_dir=to_absolute_path(cfg.log_dir))
    elif backend == "csv":
        from torchrl.record.loggers import CSVLogger

        tb = CSVLogger(exp_name, log_dir=to_absolute_path(cfg.log_dir))
    elif backend is not None:
        raise ValueError(f"logger.backend must be tensorboard, csv or null, got {backend!r}")
    log.info("training %s on %s: %s", algo, env, hp)
    config = {"algorithm": algo, "env": env, "seed": int(cfg.seed), **hp}
    start = time.perf_counter()
    res = train_oracle(env, algo, seed=int(cfg.seed), out_path=out, tb_logger=tb,
                       progress=bool(cfg.progress), config=config, **hp)
    wall = time.perf_counter() - start
    log.info("best eval return %.1f after %d frames, %.0f s; checkpoint %s",
             res.best_return, res.frames, wall, res.path)
    if res.path is None:
        return res.best_return
    if cfg.benchmark_episodes:
        meta = benchmark_checkpoint(res.path, episodes=int(cfg.benchmark_episodes), wall_time_s=wall)
        mean, std = meta["benchmark_return_mean"], meta["benchmark_return_std"]
        ok = mean >= MIN_RETURNS[env]
        log.info("benchmark over %d unseen episodes: %.1f ± %.1f (minimum %.1f: %s)",
                 cfg.benchmark_episodes, mean, std, MIN_RETURNS[env], "PASS" if ok else "FAIL")
        if cfg.ship:
            if ok:
                log.info("shipped to %s", ship_checkpoint(res.path))
            else:
                log.warning("not shipped: below the minimum")
        return mean
    return res.best_return


main = hydra.main(config_path="../conf", config_name="train_oracle", version_base=None)(run)

if __name__ == "__main__":
    main()
