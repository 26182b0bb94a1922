"""ITER (Algorithm 1 of the paper): distil an oracle into an oblique tree, iteratively.

    python examples/iter.py env=pendulum depth=5
    python examples/iter.py env=cartpole depth=1 tree=cart seed=3
    python examples/iter.py -m env=cartpole,pendulum depth=1,2,3 seed=0,1 [hydra/launcher=joblib]
    python examples/iter.py oracle=none env=acrobot depth=1   # no oracle: a direct search (DIRECT+OPCT)

Results go to the Hydra run directory: tree.pt, tree.txt (the rules), summary.json, TensorBoard events.
Every option: python examples/iter.py --help (config groups) and --cfg job (the composed config).
The installed command runs the same application: torchrl-trees distill env=pendulum depth=5
"""

from torchrl_trees.cli import hydra_app

main = hydra_app("config")  # the app of `torchrl-trees distill`, with torchrl_trees/conf/config.yaml

if __name__ == "__main__":
    main()
