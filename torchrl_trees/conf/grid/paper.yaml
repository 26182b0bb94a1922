# @package _global_
# The paper's grid: 7 envs x depths 1..10 x seeds 0..9 x samplers {iter, eps, bb} x trees {opct, cart}
# (4200 runs). Selected by experiment=paper_grid; combine with other settings as +grid=paper, e.g.
#   python examples/iter.py experiment=quick +grid=paper grid.envs=[mountaincar] grid.depths=[1,2]
# Shrink it with list overrides (brackets, not commas: a comma would sweep the list itself):
#   grid.envs=[mountaincar,pendulum] grid.depths=[1,2,3] grid.seeds=[0,1] grid.samplers=[iter] grid.trees=[opct]
# Run it in parallel with hydra/launcher=joblib (all local cores; each job uses one torch thread) or
# on a cluster with hydra/launcher=slurm (conf/hydra/launcher/slurm.yaml). Then
#   python -m torchrl_trees.report <the sweep dir> --out report
grid:
  envs: [acrobot, cartpole, cartpole_swingup, lunarlander, mountaincar, mountaincar_continuous, pendulum]
  depths: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]
  seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
  samplers: [iter, eps, bb]
  trees: [opct, cart]

hydra:
  mode: MULTIRUN
  sweeper:
    params:             # ${sweep:[a,b]} -> "a,b": torchrl_trees.experiment registers the resolver,
      env: ${sweep:${grid.envs}}          # imported by the callback below
      sampler: ${sweep:${grid.samplers}}
      tree: ${sweep:${grid.trees}}
      depth: ${sweep:${grid.depths}}
      seed: ${sweep:${grid.seeds}}
  callbacks:
    progress:           # logs "runs done/total, elapsed, ETA" after each job; <sweep dir>/progress.json
      _target_: torchrl_trees.experiment.sweeps.SweepProgress
  job_logging:          # show the progress line on the console (the job's console shows warnings only)
    handlers:
      progress:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stderr
    loggers:
      torchrl_trees.experiment.sweeps:
        level: INFO
        handlers: [progress]
        propagate: false
