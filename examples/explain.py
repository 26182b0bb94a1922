"""Explain the tree of finished runs (the paper's §4.3-4.4 and beyond), into <run dir>/explain/.

    python examples/explain.py run_dir=outputs/mountaincar/iter-opct-d1-s0/<time>
    python examples/explain.py run_dir=multirun/<time>          # every run of a sweep
    python examples/explain.py run_dir=... features=[theta,theta_dot] sensitivity_step=5

Writes explain.md (open it in any Markdown viewer), the PNGs it embeds, tree.dot, timings.json,
and the same figures to TensorBoard (tensorboard --logdir <run dir>).
"""

import logging
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from torchrl_trees.explain import explain_run, find_runs

CONF = str(Path(__file__).resolve().parents[1] / "conf")


@hydra.main(config_path=CONF, config_name="explain", version_base=None)
def main(cfg: DictConfig) -> None:
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    runs = find_runs(Path(cfg.run_dir).expanduser())
    if not runs:
        raise SystemExit(f"no run directory (with a summary.json) under {cfg.run_dir!r}")
    features = OmegaConf.to_container(cfg.features) if cfg.features is not None else None
    for run_dir in runs:
        result = explain_run(
            run_dir, episodes=cfg.episodes, resolution=cfg.resolution, features=features,
            episode=cfg.episode, max_distance_nodes=cfg.max_distance_nodes,
            sensitivity_step=cfg.sensitivity_step, threshold_mode=cfg.threshold_mode,
            tensorboard=cfg.tensorboard, dpi=cfg.dpi, progress=cfg.progress, num_threads=cfg.num_threads,
        )
        cost = ", ".join(f"{k} {v:.1f} s" for k, v in result.timings.items())
        print(f"{result.markdown} ({cost})")


if __name__ == "__main__":
    main()
