"""RunDir directly: complete or not, atomic writes, bounded reads that name the file, find_runs."""

import json
import os

import pytest
import torch

from torchrl_trees._io import UntrustedInputError
from torchrl_trees.modules import ObliqueTree
from torchrl_trees.rundir import SUMMARY_MAX_BYTES, RunDir, find_runs


def test_a_run_is_complete_once_its_summary_is_written_last(tmp_path):
    run = RunDir(tmp_path / "run")
    assert not run.complete
    tree = ObliqueTree(torch.tensor([[0.0, 1.0]]), torch.tensor([0.0]), torch.eye(3)[[0, 2]])
    paths = run.write_tree(tree)
    assert set(paths) == {"tree", "rules"} and not run.complete  # a tree alone is no finished run
    assert run.tree().n_parameters() == tree.n_parameters()
    assert paths["rules"].read_text() == tree.to_text() + "\n"
    run.write_summary({"env": "mountaincar", "depth": 1, "std": None})
    assert run.complete and run.read_summary() == {"env": "mountaincar", "depth": 1, "std": None}
    assert run.summary_path.read_text() == json.dumps(run.read_summary(), indent=2) + "\n"
    assert os.fspath(run) == str(tmp_path / "run") and RunDir(str(tmp_path / "run")).path == run.path
    (tmp_path / "fifo").mkdir()
    if hasattr(os, "mkfifo"):  # a summary.json that is not a regular file is no complete run
        os.mkfifo(tmp_path / "fifo" / "summary.json")
        assert not RunDir(tmp_path / "fifo").complete


@pytest.mark.parametrize(("bad", "error"), [({"nan": float("nan")}, ValueError), ({"x": object()}, TypeError)])
def test_a_summary_whose_writing_fails_leaves_the_earlier_one_whole(tmp_path, bad, error):
    run = RunDir(tmp_path)
    run.write_summary({"depth": 1})
    with pytest.raises(error):
        run.write_summary({"depth": 2, "pad": "x" * 100_000, **bad})  # fails after writing the pad
    assert run.read_summary() == {"depth": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]  # no temporary file left
    fresh = RunDir(tmp_path / "fresh")
    with pytest.raises(error):
        fresh.write_summary(bad)
    assert not fresh.complete and not list(fresh.path.iterdir())


@pytest.mark.parametrize(("content", "message"), [
    ('{"deep": ' + "[" * 100 + "]" * 100 + "}", "nests deeper than 32 levels"),
    (json.dumps({"pad": "x" * SUMMARY_MAX_BYTES}), f"more than the {SUMMARY_MAX_BYTES:,} bytes"),
    ('["a", "list"]', "must be a JSON object, got a JSON array of 2 entries"),
    ('{"depth": ', "is not JSON: Expecting value"),
    (b'{"env": "\xff"}', "not UTF-8"),
])
def test_a_bad_summary_is_refused_with_the_file_name(tmp_path, content, message):
    path = tmp_path / "summary.json"
    path.write_bytes(content) if isinstance(content, bytes) else path.write_text(content)
    run = RunDir(tmp_path)
    assert run.complete  # complete, but not readable: a reader says so, naming the file
    with pytest.raises(ValueError, match=message) as err:
        run.read_summary()
    assert str(path) in str(err.value) and len(str(err.value)) < 1000


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_a_fifo_summary_is_refused_not_waited_on(tmp_path):
    os.mkfifo(tmp_path / "summary.json")
    with pytest.raises(UntrustedInputError, match="not a regular file"):
        RunDir(tmp_path).read_summary()


def test_find_runs_walks_a_nested_sweep(tmp_path):
    sweep = tmp_path / "sweep"
    for name in ("pendulum/iter-d2-s0", "cartpole/iter-d1-s1", "cartpole/iter-d1-s0", "deep/a/b/c/run"):
        RunDir(sweep / name).write_summary({"name": name})
    RunDir(sweep / "cartpole/iter-d1-s0/explain/nested").write_summary({})  # inside a run: its own
    RunDir(sweep / ".hidden/run").write_summary({})
    (sweep / "cartpole" / "killed" / ".hydra").mkdir(parents=True)  # started, never finished
    (sweep / "empty").mkdir()
    (sweep / "report").mkdir()
    RunDir(sweep / "report" / "copy").write_summary({})
    unfinished = []
    runs = find_runs(sweep, exclude=(sweep / "report",), unfinished=unfinished)
    assert [r.path.relative_to(sweep).as_posix() for r in runs] == [
        "cartpole/iter-d1-s0", "cartpole/iter-d1-s1", "deep/a/b/c/run", "pendulum/iter-d2-s0"]
    assert all(r.complete for r in runs)
    assert [r.path.relative_to(sweep).as_posix() for r in unfinished] == ["cartpole/killed", "empty"]
    assert [r.path for r in find_runs(sweep / "pendulum" / "iter-d2-s0")] == [sweep / "pendulum" / "iter-d2-s0"]
    assert find_runs(sweep / "empty") == []
    with pytest.raises(FileNotFoundError, match="does not exist or is not a directory"):
        find_runs(sweep / "nope")
