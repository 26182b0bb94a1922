"""ITER (Algorithm 1 of the paper): distil an oracle into an oblique tree, iteratively.

    python examples/iter.py env=pendulum depth=5
    python examples/iter.py env=cartpole depth=1 tree=cart seed=3
    python examples/iter.py -m env=cartpole,pendulum depth=1,2,3 seed=0,1 [hydra/launcher=joblib]

Results go to the Hydra run directory: tree.pt, tree.txt (the rules), summary.json, TensorBoard events.
Every option: python examples/iter.py --help (config groups) and --cfg job (the composed config).
"""

from utils_distill import make_main

main = make_main("config")

if __name__ == "__main__":
    main()
