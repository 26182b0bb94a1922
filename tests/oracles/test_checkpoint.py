"""Checkpoint round trip, atomic writes, and clear errors for corrupt / foreign / wrong-env files."""

import os
import pickle
from unittest import mock

import pytest
import torch
from tensordict import TensorDict

from torchrl_trees.oracles import OracleNet, load_checkpoint, load_oracle, save_checkpoint


def _net():
    torch.manual_seed(0)
    return OracleNet(4, 2, hidden=(8,), obs_loc=[0.1, 0.2, 0.3, 0.4], obs_scale=[1.0, 2.0, 3.0, 4.0])


def test_round_trip_gives_the_same_actions_and_metadata(tmp_path):
    net = _net()
    path = save_checkpoint(tmp_path / "c.pt", net, env="cartpole", algorithm="ppo",
                           metadata={"frames": 7, "nested": {"x": (1, 2)}, "version": torch.__version__})
    actor = load_oracle(path)
    obs = torch.randn(32, 4)
    expected = net(obs).argmax(-1)  # the original network's greedy action
    assert torch.equal(actor(TensorDict(observation=obs, batch_size=[32]))["action"], expected)
    info = actor.oracle_info
    assert info["env"] == "cartpole" and info["algorithm"] == "ppo"
    assert info["metadata"]["frames"] == 7 and info["metadata"]["nested"] == {"x": [1, 2]}
    assert isinstance(info["metadata"]["version"], str)
    # plain data only: the file loads with weights_only=True outside our loader as well
    raw = torch.load(path, weights_only=True)
    assert set(raw["state_dict"]) == set(net.state_dict())
    assert [p.name for p in tmp_path.iterdir()] == ["c.pt"]  # no temporary file left behind


def test_failed_write_keeps_the_previous_file(tmp_path, monkeypatch):
    path = save_checkpoint(tmp_path / "c.pt", _net(), env="cartpole", algorithm="ppo", metadata={})
    before = path.read_bytes()

    def broken_save(obj, f, *args, **kwargs):
        f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(path, _net(), env="cartpole", algorithm="dqn", metadata={})
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["c.pt"]


def test_checkpoint_for_another_env_is_rejected(tmp_path):
    path = save_checkpoint(tmp_path / "c.pt", _net(), env="cartpole", algorithm="ppo", metadata={})
    with pytest.raises(ValueError, match="oracle for 'cartpole', not for 'acrobot'"):
        load_oracle(path, env="acrobot")


def test_truncated_and_garbage_files_give_clear_errors(tmp_path):
    good = save_checkpoint(tmp_path / "c.pt", _net(), env="cartpole", algorithm="ppo", metadata={})
    trunc = tmp_path / "trunc.pt"
    trunc.write_bytes(good.read_bytes()[:100])
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(os.urandom(256))
    for p in (trunc, garbage):
        with pytest.raises(ValueError, match="not a readable oracle checkpoint") as err:
            load_oracle(p)
        assert "weights_only" not in str(err.value)  # never advise unsafe loading


def test_pickled_objects_are_never_unpickled(tmp_path):
    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned",))

    p = tmp_path / "evil.pt"
    with open(p, "wb") as f:
        pickle.dump({"format": "torchrl_trees.oracle", "payload": Evil()}, f)
    with pytest.raises(ValueError, match="not a readable oracle checkpoint"):
        load_checkpoint(p)
    q = tmp_path / "evil_zip.pt"
    torch.save({"format": "torchrl_trees.oracle", "payload": Evil()}, q)  # a real torch.save file
    with mock.patch("os.system") as system, pytest.raises(ValueError, match="never unpickled") as err:
        load_checkpoint(q)
    system.assert_not_called()
    assert "weights_only" not in str(err.value)


def test_other_torch_files_and_missing_files(tmp_path):
    p = tmp_path / "weights.pt"
    torch.save({"weight": torch.zeros(3)}, p)
    with pytest.raises(ValueError, match="not a torchrl_trees oracle checkpoint"):
        load_oracle(p)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_oracle(tmp_path / "nope.pt")


def test_architecture_mismatch_is_reported(tmp_path):
    path = save_checkpoint(tmp_path / "c.pt", _net(), env="cartpole", algorithm="ppo", metadata={})
    ckpt = torch.load(path, weights_only=True)
    ckpt["state_dict"]["mlp.0.weight"] = torch.zeros(3, 4)
    torch.save(ckpt, path)
    with pytest.raises(ValueError, match="weights do not match"):
        load_oracle(path)
    ckpt["env"] = "pendulum"  # obs_dim 4 is not Pendulum's 3
    torch.save(ckpt, path)
    with pytest.raises(ValueError, match="does not match 'pendulum'"):
        load_oracle(path)
