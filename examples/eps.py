"""EPS: distil an oracle into a tree fitted to samples of the oracle's own episodes.

    python examples/eps.py env=pendulum depth=5
    python examples/eps.py -m env=cartpole,pendulum depth=1,2,3 seed=0,1

Same options and outputs as examples/iter.py (torchrl_trees/conf/eps.yaml = config.yaml with sampler=eps).
"""

from torchrl_trees.cli import hydra_app

main = hydra_app("eps")  # = torchrl-trees distill --config-name eps

if __name__ == "__main__":
    main()
