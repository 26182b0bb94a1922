"""The one ``@hydra.main`` behind examples/iter.py, eps.py and bb.py (they differ only in the config)."""

from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

# importing torchrl_trees.experiment registers ${config_hash:}, used in the run directories' names
from torchrl_trees.experiment import one_line, run

CONF = str(Path(__file__).resolve().parents[1] / "conf")


def make_main(config_name: str):
    """A Hydra entry point distilling with ``conf/<config_name>.yaml``."""

    @hydra.main(config_path=CONF, config_name=config_name, version_base=None)
    def main(cfg: DictConfig) -> float:
        outcome = run(cfg, HydraConfig.get().runtime.output_dir)
        if outcome.skipped:
            print(f"skipping {outcome.directory}, complete: {one_line(outcome.summary)}")
        else:
            print(one_line(outcome.summary))
        return outcome.summary["test_return_mean"]  # for sweepers that optimise the test return

    return main
