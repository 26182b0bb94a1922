"""Explain the tree of finished runs (the paper's §4.3-4.4 and beyond), into <run dir>/explain/.

    python examples/explain.py run_dir=outputs/mountaincar/iter-opct-d1-s0-<hash>
    python examples/explain.py run_dir=multirun/<time>          # every run of a sweep
    python examples/explain.py run_dir=... features=[theta,theta_dot] sensitivity_step=5

Writes explain.md (open it in any Markdown viewer), the PNGs it embeds, tree.dot, timings.json,
and the same figures to TensorBoard (tensorboard --logdir <run dir>). Options: torchrl_trees/conf/
explain.yaml. The installed command runs the same application: torchrl-trees explain run_dir=...
"""

from torchrl_trees.cli import hydra_app

main = hydra_app("explain")  # torchrl_trees.cli.explain_job with torchrl_trees/conf/explain.yaml

if __name__ == "__main__":
    main()
