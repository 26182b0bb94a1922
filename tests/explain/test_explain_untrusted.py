"""explain_run on hostile run directories: bounded summaries, no oracle from elsewhere, inert Markdown.

A name with a `$` pair is drawn as it is, never parsed as mathtext (which would fail the figure)."""

import importlib
import json
import os
import re
import shutil
from pathlib import Path

import pytest
import torch
from explain_reference import assert_inert_markdown, mountaincar_tree, write_run

from torchrl_trees._io import UntrustedInputError
from torchrl_trees.explain import explain_run, load_oracle_of, load_run
from torchrl_trees.modules import ObliqueTree
from torchrl_trees.oracles import ZOO_DIR

report_module = importlib.import_module("torchrl_trees.explain.report")


def edit_summary(run_dir, **changes):
    path = run_dir / "summary.json"
    summary = json.loads(path.read_text())
    summary.update(changes)
    path.write_text(json.dumps(summary))
    return path


@pytest.fixture
def no_rollouts(monkeypatch):
    """Fail the test if the explainer starts evaluating (allocating episodes) at all."""
    def boom(*args, **kwargs):
        raise AssertionError(f"evaluate was called (episodes={kwargs.get('episodes')})")

    monkeypatch.setattr(report_module, "evaluate", boom)


def test_a_huge_test_episodes_is_refused_before_any_allocation(tmp_path, no_rollouts):
    run_dir = write_run(tmp_path / "run", "mountaincar", mountaincar_tree())
    path = edit_summary(run_dir, test_episodes=1e9)
    with pytest.raises(ValueError, match=r"summary\.json.*'test_episodes' must be an integer in 1\.\.10000, "
                                         r"got 1000000000\.0") as err:
        explain_run(run_dir, progress=False)
    assert str(path) in str(err.value)
    edit_summary(run_dir, test_episodes=10**9)
    with pytest.raises(ValueError, match=r"'test_episodes' must be an integer in 1\.\.10000"):
        explain_run(run_dir, progress=False)


NESTED = "[" * 10_000 + "]" * 10_000


@pytest.mark.parametrize(("changes", "message"), [
    ({"test_episodes": 0}, r"'test_episodes' must be an integer in 1\.\.10000"),
    ({"test_episodes": "3"}, r"'test_episodes' must be an integer"),
    ({"test_episodes": True}, r"'test_episodes' must be an integer"),
    ({"seed": 1.5}, r"'seed' must be an integer in"),
    ({"seed": 10**30}, r"'seed' must be an integer in"),
    ({"env": "<script>"}, r"'env' must be one of acrobot, "),
    ({"env": "m" * 1_000_000}, r"'env' must be one of .*\(1,000,000 characters\)"),
    ({"sampler": "<script>"}, r"'sampler' must be null or a name matching"),
    ({"tree": "x\n# heading"}, r"'tree' must be null or a name matching"),
    ({"config": "x"}, r"'config' must be null or an object"),
    ({"config": {"oracle": {"algorithm": "`x`"}}}, r"'config\.oracle\.algorithm' must be"),
    ({"config": {"oracle": {"path": 3}}}, r"'config\.oracle\.path' must be null or a path"),
    ({"config": {"oracle": {"algorithm": "sb3", "path": "x.zip", "clip_mean": "big"}}},
     r"'config\.oracle\.clip_mean' must be null or a finite number"),
])
def test_every_summary_field_is_checked_with_its_limit(tmp_path, no_rollouts, changes, message):
    run_dir = write_run(tmp_path / "run", "mountaincar", mountaincar_tree())
    edit_summary(run_dir, **changes)
    with pytest.raises(ValueError, match=message) as err:
        load_run(run_dir)
    assert str(run_dir / "summary.json") in str(err.value) and len(str(err.value)) < 1000


@pytest.mark.parametrize(("content", "message"), [
    ('{"env": "mountaincar", "deep": ' + NESTED + "}", "nests deeper than 32 levels"),
    (json.dumps({"env": "m" * 8_000_000}), "more than the 4,194,304 bytes"),
    ("[1, 2]", "'<root>' must be a JSON object"),
])
def test_an_oversized_or_deep_summary_is_refused_unparsed(tmp_path, no_rollouts, content, message):
    run_dir = write_run(tmp_path / "run", "mountaincar", mountaincar_tree())
    (run_dir / "summary.json").write_text(content)
    with pytest.raises(ValueError, match=message):
        load_run(run_dir)


def test_an_oracle_path_outside_the_run_directory_is_never_loaded(tmp_path):
    elsewhere = tmp_path / "elsewhere" / "oracle.pt"
    elsewhere.parent.mkdir()
    shutil.copy(ZOO_DIR / "mountaincar.pt", elsewhere)
    run_dir = write_run(tmp_path / "run", "mountaincar", mountaincar_tree())
    edit_summary(run_dir, config={"oracle": {"algorithm": "ppo", "path": str(elsewhere)}})
    with pytest.raises(UntrustedInputError, match=r"'config\.oracle\.path' names .*outside the run directory"
                                                  r".*explain_run\(run_dir, oracle="):
        load_run(run_dir)
    summary = json.loads((run_dir / "summary.json").read_text())
    with pytest.raises(UntrustedInputError, match="outside the run directory"):
        load_oracle_of(summary)  # no run directory: no path a summary names is opened
    # the caller's own oracle is loaded wherever it lies (a path or an actor)
    run = load_run(run_dir, oracle=elsewhere)
    assert sum(p.numel() for p in run.oracle.parameters()) > 100
    assert load_run(run_dir, oracle=run.oracle).oracle is run.oracle
    # a file the run directory holds itself is allowed
    shutil.copy(elsewhere, run_dir / "oracle.pt")
    edit_summary(run_dir, config={"oracle": {"algorithm": "ppo", "path": str(run_dir / "oracle.pt")}})
    assert load_run(run_dir).oracle is not None
    # a symlink out of the run directory is not inside it
    (run_dir / "link.pt").symlink_to(elsewhere)
    edit_summary(run_dir, config={"oracle": {"algorithm": "ppo", "path": str(run_dir / "link.pt")}})
    with pytest.raises(UntrustedInputError, match="outside the run directory"):
        load_run(run_dir)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_a_fifo_or_oversized_oracle_in_the_run_directory_is_refused(tmp_path):
    run_dir = write_run(tmp_path / "run", "mountaincar", mountaincar_tree())
    os.mkfifo(run_dir / "oracle.pt")  # opening it would block until a writer comes
    edit_summary(run_dir, config={"oracle": {"algorithm": "ppo", "path": str(run_dir / "oracle.pt")}})
    with pytest.raises(FileNotFoundError, match="not a regular file"):
        load_run(run_dir)
    (run_dir / "oracle.pt").unlink()
    with open(run_dir / "oracle.pt", "wb") as f:
        f.truncate(65 * 2**20)  # sparse: 65 MiB that take no disk
    with pytest.raises(UntrustedInputError, match=r"more than the 67,108,864 bytes"):
        load_run(run_dir)


HOSTILE_FEATURES = ("<script>alert(1)</script>|`x`", "# h ![](http://evil.example/x.png) ``` $x^$")
HOSTILE_ACTIONS = ("a|b", "<img src=x onerror=alert(1)>", "``c`` [l](http://evil.example)")
OUR_HEADINGS = re.compile(r"#{1,2} (mountaincar: ITER\+OPCT tree of depth 1, seed 0$|Decision surfaces$|"
                          r"The tree$|Distance to the hyperplanes$|Sensitivity$|Compactness$|"
                          r"Where tree and oracle disagree$|Feature importance$|Cost$)")


def test_hostile_feature_and_action_names_reach_explain_md_inert(tmp_path):
    tree = ObliqueTree(torch.tensor([[0.0, 1.0]]), torch.tensor([0.0]), torch.eye(3)[[0, 2]],
                       feature_names=HOSTILE_FEATURES, action_names=HOSTILE_ACTIONS)
    run_dir = write_run(tmp_path / "run", "mountaincar", tree, test_episodes=1)
    result = explain_run(run_dir, resolution=10, sensitivity_step=100, tensorboard=False, progress=False)
    text = result.markdown.read_text()
    assert_inert_markdown(text, OUR_HEADINGS)
    assert "def policy(x):" in text
    assert "| leaf 0 | `action = 0 (a\\|b)` |" in text  # the | escaped inside the code span


def test_an_sb3_oracle_is_loaded_from_the_run_directory_or_from_the_caller(tmp_path):
    data = Path(__file__).resolve().parents[1] / "data" / "a2c_cartpole.zip"
    tree = ObliqueTree(torch.tensor([[0.0, 0.0, 1.0, 0.0]]), torch.tensor([0.0]), torch.eye(2))
    run_dir = write_run(tmp_path / "run", "cartpole", tree)
    edit_summary(run_dir, config={"oracle": {"algorithm": "sb3", "path": str(data), "activation": None}})
    with pytest.raises(UntrustedInputError, match="outside the run directory"):
        load_run(run_dir)
    assert load_run(run_dir, oracle=data).oracle.oracle_info["algorithm"] == "sb3-a2c"
    shutil.copy(data, run_dir / "model.zip")
    edit_summary(run_dir, config={"oracle": {"algorithm": "sb3", "path": str(run_dir / "model.zip"),
                                             "obs_normalization": str(tmp_path / "stats.npz")}})
    with pytest.raises(UntrustedInputError, match=r"'config\.oracle\.obs_normalization' names .*outside"):
        load_run(run_dir)  # the statistics file is opened only from the run directory too
    edit_summary(run_dir, config={"oracle": {"algorithm": "sb3", "path": str(run_dir / "model.zip")}})
    assert load_run(run_dir).oracle.oracle_info["algorithm"] == "sb3-a2c"
    assert load_run(run_dir, oracle="cartpole").oracle.oracle_info["algorithm"] != "sb3-a2c"
