"""The example scripts run as a user runs them (a subprocess), with tiny overrides."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from torchrl_trees.modules import ObliqueTree

ROOT = Path(__file__).resolve().parents[1]


def run_script(script, *overrides, cwd):
    env = dict(os.environ, PYTHONWARNINGS="ignore", OMP_NUM_THREADS="1")
    return subprocess.run(
        [sys.executable, str(ROOT / "examples" / script), *overrides],
        cwd=cwd, env=env, capture_output=True, text=True, timeout=600,
    )


@pytest.mark.parametrize("script", ["iter.py", "eps.py", "bb.py"])
def test_distillation_script_writes_its_outputs(script, tmp_path):
    run_dir = tmp_path / "run"
    proc = run_script(script, "experiment=quick", "env=cartpole", "depth=2", "logger=tensorboard",
                      f"hydra.run.dir={run_dir}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "cartpole" in proc.stdout and "test return" in proc.stdout
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["sampler"] == script.removesuffix(".py") and summary["depth"] == 2
    for key in ("oracle_return", "selection_return", "test_return_mean", "test_return_std",
                "dataset_size", "oracle_queries", "n_parameters", "wall_time"):
        assert key in summary
    assert set(summary["wall_time"]) >= {"fitting", "evaluation", "labelling", "total"}
    tree = ObliqueTree.load(run_dir / "tree.pt")
    assert tree.depth == 2 and tree.n_parameters() == summary["n_parameters"]
    rules = (run_dir / "tree.txt").read_text()
    assert any(name in rules for name in ("x", "x_dot", "theta", "theta_dot"))  # named features
    assert list(run_dir.glob("tensorboard/**/events.out.tfevents.*"))
    assert not list(run_dir.rglob("*.tmp"))  # atomic writes leave no temporary files


def test_multirun_sweep(tmp_path):
    proc = run_script("iter.py", "-m", "experiment=quick", "env=cartpole,mountaincar", "depth=1,2",
                      f"hydra.sweep.dir={tmp_path / 'sweep'}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summaries = sorted((tmp_path / "sweep").rglob("summary.json"))
    got = {(json.loads(p.read_text())["env"], json.loads(p.read_text())["depth"]) for p in summaries}
    assert got == {("cartpole", 1), ("cartpole", 2), ("mountaincar", 1), ("mountaincar", 2)}


def test_an_sb3_checkpoint_is_the_oracle(tmp_path):
    data = Path(os.environ.get("TORCHRL_TREES_SB3_DATA", ROOT.parent / "shared" / "data" / "sb3"))
    run_dir = tmp_path / "run"
    proc = run_script("iter.py", "experiment=quick", "env=cartpole", "depth=1", "oracle=sb3",
                      f"oracle.path={data / 'cp_ppo.zip'}", "evaluate_oracle=true",
                      f"hydra.run.dir={run_dir}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["config"]["oracle"]["algorithm"] == "sb3"
    assert summary["oracle_return"] == 500.0  # the paper's CartPole PPO balances every test episode
    # an SB3 model of another env is refused before any work
    proc = run_script("iter.py", "experiment=quick", "env=pendulum", "oracle=sb3",
                      f"oracle.path={data / 'cp_ppo.zip'}", f"hydra.run.dir={tmp_path / 'bad'}", cwd=tmp_path)
    assert proc.returncode != 0 and "pendulum" in proc.stderr
    assert not (tmp_path / "bad" / "summary.json").exists()


def test_bad_config_fails_with_a_clear_message(tmp_path):
    proc = run_script("iter.py", "experiment=quick", "depth=0", f"hydra.run.dir={tmp_path}", cwd=tmp_path)
    assert proc.returncode != 0 and "depth must be an integer >= 1" in proc.stderr
    proc = run_script("iter.py", "sampler=dagger", cwd=tmp_path)
    assert proc.returncode != 0 and "Available options" in proc.stderr

