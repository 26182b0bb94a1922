"""The one ``@hydra.main`` behind examples/iter.py, eps.py and bb.py (they differ only in the config)."""

import logging
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from torchrl_trees.experiment import one_line, run

CONF = str(Path(__file__).resolve().parents[1] / "conf")


def make_main(config_name: str):
    """A Hydra entry point distilling with ``conf/<config_name>.yaml``."""

    @hydra.main(config_path=CONF, config_name=config_name, version_base=None)
    def main(cfg: DictConfig) -> float:
        logging.getLogger("torchrl").setLevel(logging.WARNING)
        result = run(cfg, HydraConfig.get().runtime.output_dir)
        print(one_line(result))
        return result.test_return  # for sweepers that optimise the test return

    return main
