# @package _global_
# The paper's whole grid (Figure 2, Tables 2-4) from one command, with this project's default
# settings (add final_episodes=0 for the paper's own protocol, as experiment=paper):
#   python examples/iter.py experiment=paper_grid hydra/launcher=joblib
# Shrink it: grid.envs=[mountaincar,pendulum] grid.depths=[1,2,3] grid.seeds=[0,1] grid.samplers=[iter]
# grid.trees=[opct] (see conf/grid/paper.yaml). Report: python -m torchrl_trees.report <sweep dir> --out DIR
defaults:
  - /grid: paper
