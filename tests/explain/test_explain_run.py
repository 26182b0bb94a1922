"""explain_run and examples/explain.py on run directories as the distillation scripts leave them."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from explain_reference import mountaincar_tree, write_run

from torchrl_trees.envs import make_env
from torchrl_trees.explain import explain_run, find_runs, load_run
from torchrl_trees.modules import ObliqueTree, TreePolicy
from torchrl_trees.rollout import evaluate

ROOT = Path(__file__).resolve().parents[2]
FIGURES = {"decision_surface", "tree", "distance", "sensitivity", "disagreement", "importance"}


def check_outputs(out: Path) -> str:
    text = (out / "explain.md").read_text()
    embedded = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert {Path(p).stem for p in embedded} == FIGURES
    for p in embedded:
        assert (out / p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "tree.dot").read_text().startswith("digraph")
    assert set(json.loads((out / "timings.json").read_text())) >= FIGURES | {"evaluation"}
    assert not list(out.rglob("*.tmp"))
    return text


def test_mountaincar_run_is_explained_with_the_runs_own_test_returns(tmp_path):
    tree = mountaincar_tree()
    run_dir = write_run(tmp_path / "run", "mountaincar", tree, seed=5, test_episodes=3)
    result = explain_run(run_dir, resolution=20, sensitivity_step=50, progress=False)
    assert set(result.figures) == FIGURES and result.out_dir == run_dir / "explain"
    text = check_outputs(result.out_dir)
    run = load_run(run_dir)
    expected = evaluate(TreePolicy(tree, make_env("mountaincar").action_spec), "mountaincar",
                        episodes=3, seed=run.test_seed, progress=False).returns.double().mean()
    assert f"mean return **{float(expected):.2f}** over 3 test episodes" in text
    assert "def policy(x):" in text and "| tree (depth 1, D = 2) | 5 |" in text
    assert list((run_dir / "tensorboard").glob("events.out.tfevents.*"))


def test_pendulum_run_slices_on_the_angle(tmp_path):
    g = torch.Generator().manual_seed(0)
    tree = ObliqueTree(torch.randn(3, 3, generator=g), torch.zeros(3), torch.randn(4, 1, generator=g),
                       kind="regression", feature_names=("cos_theta", "sin_theta", "theta_dot"),
                       action_names=("torque",))
    run_dir = write_run(tmp_path / "run", "pendulum", tree, test_episodes=2)
    result = explain_run(run_dir, resolution=10, sensitivity_step=100, tensorboard=False, progress=False)
    text = check_outputs(result.out_dir)
    assert "## Feature importance" in text and "| #0 |" in text
    assert not (run_dir / "tensorboard").exists()


def test_bad_input_is_refused_before_work(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a finished run directory"):
        explain_run(tmp_path)
    run_dir = write_run(tmp_path / "run", "mountaincar", mountaincar_tree())
    with pytest.raises(ValueError, match="threshold_mode"):
        explain_run(run_dir, threshold_mode="stretch")
    with pytest.raises(ValueError, match="features must name two axes"):
        explain_run(run_dir, features=["position", "speed"], progress=False)


def test_the_script_explains_every_run_of_a_sweep(tmp_path):
    sweep = tmp_path / "sweep"
    for seed in (0, 1):
        write_run(sweep / "mountaincar" / f"iter-opct-d1-s{seed}", "mountaincar", mountaincar_tree(),
                  seed=seed, test_episodes=2)
    assert len(find_runs(sweep)) == 2
    env = dict(os.environ, PYTHONWARNINGS="ignore", OMP_NUM_THREADS="1")
    proc = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "explain.py"), f"run_dir={sweep}", "resolution=10",
         "sensitivity_step=100", "tensorboard=false", "progress=false"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    for run_dir in find_runs(sweep):
        check_outputs(run_dir.path / "explain")
    assert proc.stdout.count("explain.md") == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sweep"]  # nothing beside the runs
    assert len(find_runs(sweep)) == 2  # the explain/ directories are not runs
