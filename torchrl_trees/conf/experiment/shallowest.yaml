# @package _global_
# ITER, then return-driven refinement of the selected tree before the test (method ITER+OPCT+R):
# CMA-ES tunes the tree's own splits and leaves for mean return on episodes of its own seed stream,
# and keeps the refined tree only if it beats the selected one on final_episodes fresh episodes.
# The test measures both trees on the same held-out episodes (summary: unrefined_test_return).
#   python examples/iter.py experiment=shallowest env=pendulum depth=2
# Every key of refine: is a field of torchrl_trees.refine.RefineOptions, which checks it.
refine:
  generations: 150      # CMA-ES generations (one batched rollout of the whole population each)
  max_env_steps: ${oc.select:refine_max_env_steps.${env.name},null}  # or stop before this many env steps
                        #   (a hard cap, final re-selection included: the env's entry below, else none)
  max_seconds: ${oc.select:refine_max_seconds.${env.name},240}  # and a cap on the whole refinement, final
                        #   re-selection included: a generation starts only if it and the final fit, by the last
                        #   one's cost (a safety cap; it makes a capped run machine-dependent: an env with an
                        #   env-step budget below has none)
  population: ${oc.select:refine_population.${env.name},40}  # candidates per generation (the env's entry
                        #   below, else 40; null: CMA-ES's 4 + 3 ln(free parameters), ~15, too few to see past
                        #   the noise on CartPole-SwingUp at depth 3)
  episodes: ${oc.select:refine_episodes.${env.name},20}  # per candidate and generation (common to all
                        #   candidates): 20, or the env's entry below
  final_episodes: 100   # fresh episodes of the final re-selection (start tree, incumbents, mean)
  finalists: 4          # recent incumbents in the final re-selection
  sigma: 0.3            # initial step size: ~0.3 rad tilt / 0.3 std shift of a hyperplane
  margin: null          # classification leaves' starting margin (null: 2.5 * sigma)
  keep_sparsity: null   # null: as the fitter grew it (a CART tree stays axis-parallel, OPCT splits tilt)
  restarts: true        # restart CMA-ES from the incumbent when it stalls

# Episodes per candidate where 20 cannot see the search's steps through the noise and episodes are
# cheap (200 steps): MountainCar's returns spread by ~15 over start positions, Pendulum's by ~80.
refine_episodes:
  mountaincar: 100
  pendulum: 100

# Env-step budgets where episodes are expensive (a budget in env steps gives the same result on every
# machine; a wall-clock cap does not). LunarLander: 6M steps, about 30 generations of 22 x 20 episodes
# (population 20: twice the generations of 40 in the same steps; seeds 0-2 test 268.3 / 264.4 / 256.0
# against 261.2 / 256.0 / 252.1 with 40), about 2.5 minutes of EnvPool on 2 cores (search_backend
# auto), the whole ITER+OPCT+R run about 4 minutes.
refine_max_env_steps:
  lunarlander: 6000000
  lunarlander_continuous: 6000000
refine_max_seconds:
  lunarlander: null
  lunarlander_continuous: null
refine_population:
  lunarlander: 20
  lunarlander_continuous: 20
