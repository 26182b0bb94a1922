# Slurm through hydra-submitit-launcher (pip install hydra-submitit-launcher): one Slurm array job
# per sweep, one task per run. Every knob of submitit_slurm works here; the usual ones:
#   python examples/iter.py experiment=paper_grid hydra/launcher=slurm \
#     hydra.launcher.partition=cpu hydra.launcher.timeout_min=120 hydra.launcher.array_parallelism=64
# A run is one process on one core (num_threads: 1), so ask for one CPU and a little memory per task.
# On one machine without Slurm, hydra/launcher=submitit_local runs the same jobs as local processes.
defaults:
  - submitit_slurm

partition: null          # the Slurm partition (sbatch --partition); null: the cluster's default
account: null            # sbatch --account, where the cluster bills by account
qos: null                # sbatch --qos
timeout_min: 120         # wall-clock limit per run in minutes (the longest paper-grid runs,
                         #   ITER at depth 10 on LunarLander, take tens of minutes on one core)
cpus_per_task: 1         # cores per run: distillation uses one torch thread
mem_gb: 4                # memory per run
nodes: 1
tasks_per_node: 1
gpus_per_node: null      # the distillation runs on CPU
array_parallelism: 256   # how many runs of the array may run at once
max_num_timeout: 1       # resubmit a run that hit timeout_min once
setup: null              # shell lines run before each task, e.g. ["source ~/venv/bin/activate"]
additional_parameters: {}  # any other sbatch option, e.g. {mail-user: me@example.org, mail-type: END}
submitit_folder: ${hydra.sweep.dir}/.submitit/%j  # submitit's logs and pickles, per Slurm job
