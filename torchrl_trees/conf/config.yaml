# Distil a trained oracle into a decision tree: torchrl-trees distill and examples/iter.py (this file),
# examples/eps.py (eps.yaml), bb.py (bb.yaml).
#   torchrl-trees distill env=pendulum depth=5        # = python examples/iter.py env=pendulum depth=5
#   python examples/iter.py -m env=cartpole,pendulum depth=1,2,3 seed=0,1
defaults:
  - oracle: td3           # conf/oracle/*.yaml; each env/*.yaml selects its shipped oracle's algorithm;
                          #   oracle=none: no oracle, the tree is searched for return directly (method
                          #   DIRECT+OPCT, torchrl_trees.direct.search; its settings: conf/oracle/none.yaml)
  - env: pendulum         # conf/env/*.yaml: acrobot, cartpole, cartpole_swingup, lunarlander,
                          #   mountaincar, mountaincar_continuous, pendulum
  - sampler: iter         # conf/sampler/*.yaml: iter (Algorithm 1), eps, bb
  - tree: opct            # conf/tree/*.yaml: opct (oblique), cart (axis-parallel)
  - logger: tensorboard   # conf/logger/*.yaml: tensorboard, csv, none
  - _self_
  - experiment: null      # optional presets from conf/experiment/*.yaml, e.g. experiment=quick

depth: 5              # tree depth d (>= 1)
seed: 0               # same config + seed -> same tree
eval_episodes: 100    # n_eps: episodes per candidate tree when picking the best
test_episodes: 100    # fresh episodes (never used for selection) for the final test of the tree
final_episodes: 100   # re-select among each iteration's best tree on fresh episodes (0: the paper's
                      #   running max over all candidates, which favours the luckiest candidate)
evaluate_oracle: true # also measure the oracle on the test episodes, for comparison
refine: null          # return-driven refinement of the selected tree before the test (see
                      #   experiment=shallowest; keys: torchrl_trees.refine.RefineOptions)
env_backend: null     # env simulation of every evaluation: null (auto: the pure-torch envs, gymnasium
                      #   for LunarLander) or envpool (EnvPool's C++ envs for every gymnasium id it has:
                      #   LunarLander(Continuous), BipedalWalker, the MuJoCo v5 tasks; several times
                      #   faster, its own physics build; pip install "torchrl-trees[envpool]")
search_backend: null  # env simulation of the search's episodes (selection, re-selection, refinement; the
                      #   test stays on env_backend): null (auto: envpool where env_backend is auto, the env
                      #   steps in gymnasium and EnvPool has it, e.g. LunarLander; else env_backend), test
                      #   (env_backend's, everywhere) or a backend by name
progress: true        # progress bar over iterations
num_threads: 1        # torch threads during the run: the work is many small ops, fastest on one thread

# One directory per distinct config: <env>/<sampler>-<tree>-d<depth>-s<seed>-<config hash> (<sampler> is
# "direct" for oracle=none), where the
# hash (torchrl_trees.experiment.config_hash) covers every resolved key that can change the result
# (all but logger, progress, num_threads). Relaunching a command skips runs whose summary.json is
# already there, redoes unfinished ones from scratch, and refuses to overwrite another config's run.
hydra:
  run:
    dir: outputs/${env.name}/${run_method:}-${tree.name}-d${depth}-s${seed}-${config_hash:}
  sweep:
    dir: multirun/${now:%Y-%m-%d_%H-%M-%S}   # pass an existing one to resume a sweep
    subdir: ${env.name}/${run_method:}-${tree.name}-d${depth}-s${seed}-${config_hash:}
  job:
    name: iter           # names the log file in the run dir
    chdir: false
  job_logging:             # the console shows warnings, the progress bar and the result line;
    handlers:              # everything at INFO goes to the run dir's <script>.log
      console:
        level: WARNING
