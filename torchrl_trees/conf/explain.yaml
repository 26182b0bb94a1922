# Explain finished runs: decision surfaces, the tree drawn, hyperplane distances, sensitivity,
# compactness, disagreement with the oracle and feature importance, written to <run>/explain/.
#   torchrl-trees explain run_dir=outputs/mountaincar/iter-opct-d1-s0-<hash>   # = python examples/explain.py ...
#   torchrl-trees explain run_dir=multirun/<time>      # every run below a sweep directory
defaults:
  - override hydra/job_logging: stdout   # console only: no log file in the working directory
  - _self_

run_dir: ???              # a run directory (summary.json + tree.pt) or a directory of runs
episodes: null            # test episodes for tree and oracle (null: the run's test_episodes, same seed)
resolution: 200           # grid points per axis of the decision surfaces
features: null            # two axes of the decision-surface slice, e.g. [theta, theta_dot]
                          #   (null: a 2-D env's box, else the two largest |w| at the root)
episode: null             # test episode of the distance plot (null: the median-return one)
max_distance_nodes: 7     # split nodes (breadth-first) that get a distance panel
sensitivity_step: 10      # sensitivity grid step in percent, over -100 .. +200 %
threshold_mode: shift     # shift: t + c*mean|w| (the paper's); scale: (1 + c)*t
oracle_path: null         # the oracle to compare with: a checkpoint .pt, an SB3 .zip or a registry name;
                          #   null: the shipped one, or the run's own file if it lies inside the run
                          #   directory; false: none, the tree alone. A run on an env outside the
                          #   registry (env=custom) has no shipped oracle: pass its oracle.path here,
                          #   e.g. oracle_path=my_model.zip (oracle= would name the distillation's group)
oracle: ${oracle_path}    # what the job reads (explain_run's oracle=); set oracle_path on the command line
tensorboard: true         # also log the figures to <run>/tensorboard
dpi: 100                  # PNG resolution
progress: true            # progress bars on the rollouts
num_threads: 1            # torch threads: the rollouts are many small ops, fastest on one thread

hydra:
  run:
    dir: .                # write nothing beside the run's own explain/ directory
  output_subdir: null
  job:
    name: explain         # as the script's name would give (torchrl-trees explain is no script)
    chdir: false
  job_logging:
    root:
      level: WARNING
