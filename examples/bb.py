"""BB: distil an oracle into a tree fitted to its labels at uniform points of the box it visits.

    python examples/bb.py env=pendulum depth=5
    python examples/bb.py -m env=cartpole,pendulum depth=1,2,3 seed=0,1

Same options and outputs as examples/iter.py (conf/bb.yaml = conf/config.yaml with sampler=bb).
"""

from utils_distill import make_main

main = make_main("bb")

if __name__ == "__main__":
    main()
