"""save/load: round trip, safe loading, clear errors for corrupt and foreign files, atomic writes."""

import os
import pickle
import zipfile
from unittest import mock

import pytest
import torch

from torchrl_trees.modules import ObliqueTree


def make_tree():
    g = torch.Generator().manual_seed(0)
    return ObliqueTree(torch.randn(2, 7, 3, generator=g), torch.randn(2, 7, generator=g),
                       torch.randn(2, 8, 1, generator=g), kind="regression",
                       feature_names=["cos", "sin", "omega"], action_names=["torque"])


def test_round_trip(tmp_path):
    tree = make_tree()
    path = tmp_path / "sub" / "tree.pt"
    tree.save(path)
    loaded = ObliqueTree.load(path)
    for name in ("weight", "threshold", "leaf_value"):
        assert torch.equal(getattr(loaded, name), getattr(tree, name))
    assert (loaded.kind, loaded.depth, loaded.feature_names, loaded.action_names) == (
        "regression", 3, ("cos", "sin", "omega"), ("torque",))
    x = torch.randn(2, 10, 3)
    assert torch.equal(loaded(x), tree(x))
    assert os.listdir(path.parent) == ["tree.pt"]  # no temporary files left behind
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's private 0600


def test_the_file_holds_only_plain_data(tmp_path):
    path = tmp_path / "tree.pt"
    make_tree().save(path)
    payload = torch.load(path, weights_only=True)  # would raise on any pickled object
    assert payload["format"] == "torchrl_trees.ObliqueTree" and payload["depth"] == 3


def test_loading_never_unpickles_objects(tmp_path):
    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned",))

    path = tmp_path / "evil.pt"
    with open(path, "wb") as f:
        torch.save({"format": "torchrl_trees.ObliqueTree", "payload": Evil()}, f)
    with mock.patch("os.system") as system, pytest.raises(ValueError, match="not a readable ObliqueTree"):
        ObliqueTree.load(path)
    system.assert_not_called()


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
@pytest.mark.parametrize("content", [b"", b"garbage bytes", pickle.dumps({"a": 1}), b"w:\n  - 1.0\n",
                                     "a text file: ä\n".encode(), bytes(range(256)) * 4])
def test_corrupt_files_give_a_clear_error(tmp_path, content):
    path = tmp_path / "bad.pt"
    path.write_bytes(content)
    with pytest.raises(ValueError, match="not a readable ObliqueTree file") as err:
        ObliqueTree.load(path)
    assert "weights_only" not in str(err.value) and "Re-running" not in str(err.value)


def test_a_foreign_torch_file_with_objects_is_refused_without_suggesting_unsafe_loading(tmp_path):
    path = tmp_path / "model.pt"
    torch.save({"net": torch.nn.Linear(2, 2)}, path)  # a whole pickled module, as people often save
    with pytest.raises(ValueError, match="never unpickled") as err:
        ObliqueTree.load(path)
    assert "weights_only" not in str(err.value)


def test_truncated_file(tmp_path):
    path = tmp_path / "tree.pt"
    make_tree().save(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="not a readable ObliqueTree file"):
        ObliqueTree.load(path)


def test_foreign_torch_files(tmp_path):
    other = tmp_path / "model.pt"
    torch.save(torch.nn.Linear(2, 2).state_dict(), other)
    with pytest.raises(ValueError, match="not an ObliqueTree file"):
        ObliqueTree.load(other)
    newer = tmp_path / "newer.pt"
    torch.save({"format": "torchrl_trees.ObliqueTree", "version": 99}, newer)
    with pytest.raises(ValueError, match="version 99"):
        ObliqueTree.load(newer)
    broken = tmp_path / "broken.pt"
    torch.save({"format": "torchrl_trees.ObliqueTree", "version": 1, "kind": "classification", "depth": 2,
                "weight": torch.zeros(3, 2), "threshold": torch.zeros(4), "leaf_value": torch.zeros(4, 2)}, broken)
    with pytest.raises(ValueError, match="inconsistent ObliqueTree file"):
        ObliqueTree.load(broken)
    with pytest.raises(FileNotFoundError):
        ObliqueTree.load(tmp_path / "missing.pt")
    assert zipfile.is_zipfile(other)


def test_a_failed_write_keeps_the_old_file(tmp_path):
    path = tmp_path / "tree.pt"
    tree = make_tree()
    tree.save(path)
    before = path.read_bytes()
    with mock.patch("torch.save", side_effect=KeyboardInterrupt), pytest.raises(KeyboardInterrupt):
        ObliqueTree(torch.zeros(1, 3), torch.zeros(1), torch.zeros(2, 1)).save(path)
    assert path.read_bytes() == before and os.listdir(tmp_path) == ["tree.pt"]
