"""BB: distil an oracle into a tree fitted to its labels at uniform points of the box it visits.

    python examples/bb.py env=pendulum depth=5
    python examples/bb.py -m env=cartpole,pendulum depth=1,2,3 seed=0,1

Same options and outputs as examples/iter.py (torchrl_trees/conf/bb.yaml = config.yaml with sampler=bb).
"""

from torchrl_trees.cli import hydra_app

main = hydra_app("bb")  # = torchrl-trees distill --config-name bb

if __name__ == "__main__":
    main()
