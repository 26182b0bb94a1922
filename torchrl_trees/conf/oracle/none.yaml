# No oracle: search the tree for return directly (method DIRECT+OPCT; torchrl_trees.direct.search).
#   python examples/iter.py oracle=none env=cartpole depth=1
#   python examples/iter.py oracle=none env=pendulum depth=2 oracle.max_env_steps=10000000
# A random policy's states place random start trees; each of `starts` independent CMA-ES runs
# (torchrl_trees.refine) tunes one for mean return; the best start is re-selected on final_episodes fresh
# episodes, then tested on the same test_episodes held-out episodes as a distilled run. Also used from
# the top level: env, depth, tree.name (opct: oblique, cart: axis-parallel, linear: oblique splits and
# dense linear leaves, continuous actions), seed, final_episodes (>= 1),
# test_episodes, env_backend, search_backend. Not used (and not in the config hash): sampler, eval_episodes,
# evaluate_oracle, tree.n_trees, tree.params; refine must stay null (the search is the refinement).
algorithm: none
init: median             # start trees: median (random hyperplanes through the median of the states reaching
                         #   each node, random leaves) or random (random offsets from the mean state, zero leaves)
starts: 3                # independent CMA-ES starts; the best is re-selected on final_episodes fresh episodes
init_episodes: 20        # random-policy episodes whose states place and scale the start trees
max_env_steps: 10000000  # hard cap on the search's env steps (random policy, every start, re-selection; the
                         #   test's are counted apart): a generation starts only if it fits at the step limit.
                         #   Seconds on the six torch envs; ~30 min for LunarLander on gymnasium (2 busy cores)
max_seconds: null        # optional wall-time cap on the starts (a safety cap; it makes a run machine-dependent)
generations: null        # per start (null: as many as the budget pays for)
population: 20           # CMA-ES candidates per generation (20 beat 40 on Pendulum d2 at 1e7 steps: more generations)
episodes: 20             # per candidate and generation (the same episodes for all candidates)
sigma: 0.5               # initial step size in the normalised units of torchrl_trees.refine.TreeCodec
margin: null             # classification leaves' starting margin (null: 2.5 * sigma; ~0 with init=random)
finalists: 4             # recent incumbents in each start's final re-selection
restarts: true           # restart CMA-ES within a start from its incumbent when it stalls
