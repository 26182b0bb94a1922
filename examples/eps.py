"""EPS: distil an oracle into a tree fitted to samples of the oracle's own episodes.

    python examples/eps.py env=pendulum depth=5
    python examples/eps.py -m env=cartpole,pendulum depth=1,2,3 seed=0,1

Same options and outputs as examples/iter.py (conf/eps.yaml = conf/config.yaml with sampler=eps).
"""

from utils_distill import make_main

main = make_main("eps")

if __name__ == "__main__":
    main()
