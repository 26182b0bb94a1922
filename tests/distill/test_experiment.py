"""Run directories (claim, skip, clean, refuse) and the result line, without running a distillation."""

import json

import pytest
import torch

from torchrl_trees import ObliqueTree
from torchrl_trees.experiment import RunDir, RunDirectoryError, one_line


def complete(directory, config_hash):
    directory.mkdir(parents=True, exist_ok=True)
    ObliqueTree(torch.tensor([[1.0, 0.0]]), torch.zeros(1), torch.eye(2)).save(directory / "tree.pt")
    (directory / "summary.json").write_text(json.dumps({"config_hash": config_hash, "depth": 3}))


def test_a_complete_run_of_the_same_config_is_skipped_untouched(tmp_path):
    complete(tmp_path, "aaaa0000")
    tree = (tmp_path / "tree.pt").read_bytes()
    with RunDir(tmp_path).claim("aaaa0000") as summary:
        assert summary["depth"] == 3
    assert (tmp_path / "tree.pt").read_bytes() == tree


def test_a_complete_summary_beside_a_damaged_tree_is_refused_not_skipped(tmp_path):
    complete(tmp_path, "aaaa0000")
    (tmp_path / "tree.pt").write_bytes((tmp_path / "tree.pt").read_bytes()[:300])  # a truncated copy
    with pytest.raises(RunDirectoryError, match=r"tree.pt cannot be loaded .*damaged or truncated.*remove the "
                                                r"directory to redo the run"):
        with RunDir(tmp_path).claim("aaaa0000"):
            pytest.fail("skipped a run whose tree cannot be loaded")


def test_the_result_line_of_a_hostile_summary_prints_no_control_characters():
    summary = {"env": "\x1b[2J\x1b[31mPWNED\nforged", "sampler": "iter", "tree": "opct", "depth": 1, "seed": 0,
               "test_return_mean": 1.0, "test_return_std": None, "test_episodes": 1, "reward_threshold": None,
               "selection_return": 1.0, "oracle_return": None, "n_parameters": 3, "wall_time": {"total": 1.0}}
    line = one_line(summary)
    assert line.isprintable() and "PWNED?forged" in line


def test_another_configs_complete_run_is_refused_and_kept(tmp_path):
    complete(tmp_path, "aaaa0000")
    with pytest.raises(RunDirectoryError, match=r"another config .*aaaa0000.*bbbb1111"):
        with RunDir(tmp_path).claim("bbbb1111"):
            pytest.fail("claimed a directory holding another config's run")
    assert RunDir(tmp_path).read_summary()["depth"] == 3


def test_an_unfinished_run_is_cleaned_of_its_artefacts_only(tmp_path):
    for name in ("tree.pt", "tree.txt", "config.yaml", ".tree.pt.x1.tmp", "notes.md"):
        (tmp_path / name).write_text("old")
    (tmp_path / "tensorboard" / "tensorboard").mkdir(parents=True)
    (tmp_path / "tensorboard" / "tensorboard" / "events.out.tfevents.1").write_text("old")
    (tmp_path / ".hydra").mkdir()
    with RunDir(tmp_path).claim("aaaa0000") as summary:
        assert summary is None
        assert sorted(p.name for p in tmp_path.iterdir()) == [".hydra", "notes.md"]  # not the user's


def test_a_directory_in_use_by_a_live_run_is_refused(tmp_path):
    with RunDir(tmp_path).claim("aaaa0000"):
        (tmp_path / "tree.pt").write_text("being written")
        with pytest.raises(RunDirectoryError, match="being written by another run"):
            with RunDir(tmp_path).claim("aaaa0000"):
                pytest.fail("two runs hold one directory")
        assert (tmp_path / "tree.pt").read_text() == "being written"
    with RunDir(tmp_path).claim("aaaa0000") as summary:  # released when the first run ends
        assert summary is None


SUMMARY = {"env": "cartpole", "sampler": "iter", "tree": "opct", "depth": 1, "seed": 0,
           "test_return_mean": 500.0, "test_return_std": None, "test_episodes": 1, "solved": True,
           "reward_threshold": 475.0, "selection_return": 500.0, "oracle_return": None,
           "n_parameters": 7, "wall_time": {"total": 1.25}}


def test_the_result_line_of_a_single_test_episode_has_no_spread():
    assert one_line(SUMMARY) == ("cartpole ITER+OPCT depth 1 seed 0: test return 500.0 over 1 episode "
                                 "(solved, threshold 475; selection 500.0), 7 parameters, 1.2 s")
    two = dict(SUMMARY, test_return_std=2.0, test_episodes=2, oracle_return=499.0)
    assert "500.0 ± 2.0 over 2 episodes" in one_line(two) and "oracle 499.0" in one_line(two)
