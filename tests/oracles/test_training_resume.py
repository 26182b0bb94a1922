"""examples/train_oracle.py ``resume=true``: an interrupted run goes on from its training state.

A resumed run restarts the training envs' episodes, so its frames after the interruption are not the
uninterrupted run's; everything else is checked to be exact: the state at the interruption is the
uninterrupted run's state at those frames, the first update after resuming starts from the saved
networks and optimisers, torch's random stream continues as in the uninterrupted run, and the
counters, optimiser steps, exploration annealing, replay layout and evaluation schedule end where
the uninterrupted run's end.
"""

import logging
import shutil
from pathlib import Path

import pytest
import torch
import train_oracle_script  # before the examples/ modules: it puts examples/ on sys.path
import train_oracle_utils
from train_oracle_utils import TrainingState, training_state_path

from torchrl_trees.oracles import OracleNet, load_checkpoint, save_checkpoint

compose_config, load_script = train_oracle_script.compose_config, train_oracle_script.load_script

COMMON = ["logger=none", "progress=false", "benchmark_episodes=0", "seed=3", "env.train.eval_episodes=1"]
# name -> (overrides, total frames, frames at the interruption's last state, state_interval)
CASES = {
    "td3": (["env=pendulum", "oracle=td3", "oracle.num_envs=2", "oracle.frames_per_batch=50",
             "oracle.utd=0.25", "oracle.init_random_frames=100", "oracle.batch_size=16", "oracle.hidden=[16]",
             "env.train.eval_interval=200"], 400, 300, 100),
    "sac": (["env=pendulum", "oracle=sac", "oracle.num_envs=2", "oracle.frames_per_batch=50",
             "oracle.utd=0.25", "oracle.init_random_frames=100", "oracle.batch_size=16", "oracle.hidden=[16]",
             "env.train.eval_interval=200"], 300, 200, 100),
    "dqn": (["env=cartpole", "oracle=dqn", "oracle.num_envs=2", "oracle.frames_per_batch=32",
             "oracle.init_random_frames=128", "oracle.utd=0.25", "oracle.batch_size=16", "oracle.hidden=[16]",
             "oracle.target_update=7", "oracle.eps_frames=300", "env.train.eval_interval=256"], 384, 256, 128),
    "ppo": (["env=cartpole", "oracle=ppo", "oracle.num_envs=4", "oracle.rollout_steps=32", "oracle.epochs=1",
             "oracle.minibatches=2", "oracle.init_random_frames=64", "oracle.hidden=[16]",
             "env.train.eval_interval=256"], 384, 256, 128),
}


class Interrupted(Exception):
    """Stands in for the kill: raised from inside an update."""


class Recorder:
    """Wraps the script's update functions and ``TrainingState.save``: what each update saw, every state."""

    def __init__(self, script, algo, monkeypatch, *, kill_after=None):
        self.rng, self.first, self.states, self.kill_after = {}, None, [], kill_after
        name = "ppo_update" if algo == "ppo" else None
        update = script.ppo_update if name else script.GRADIENT_STEPS[algo]

        def recorded(learner, data, hp, step):
            if self.kill_after is not None and step > self.kill_after:
                raise Interrupted(step)
            self.rng[step] = torch.get_rng_state()
            if self.first is None:
                self.first = (step, _clone(learner.loss.state_dict()),
                              _clone({k: o.state_dict() for k, o in learner.optimizers.items()}))
            return update(learner, data, hp, step)

        if name:
            script.ppo_update = recorded
        else:
            script.GRADIENT_STEPS = {**script.GRADIENT_STEPS, algo: recorded}
        save = TrainingState.save

        def recorded_save(state, path):
            out = save(state, path)
            self.states.append(torch.load(out, weights_only=True))
            return out

        monkeypatch.setattr(TrainingState, "save", recorded_save)


def _clone(tree):
    if isinstance(tree, torch.Tensor):
        return tree.detach().clone()
    if isinstance(tree, dict):
        return {k: _clone(v) for k, v in tree.items()}
    if isinstance(tree, list | tuple):
        return [_clone(v) for v in tree]
    return tree


def _assert_same(a, b, where="state", skip=("wall_time_s", "best_path")):
    """Exact equality of two nested state trees (tensors by value and dtype), ``skip`` keys aside."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert set(a) == set(b), f"{where}: {sorted(set(a) ^ set(b))}"
        for k in a:
            if k not in skip:
                _assert_same(a[k], b[k], f"{where}.{k}", skip)
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same(x, y, f"{where}[{i}]", skip)
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def _run(algo, out, monkeypatch, *extra, total=None, kill_after=None):
    overrides, default_total, _, interval = CASES[algo]
    script = load_script()
    recorder = Recorder(script, algo, monkeypatch, kill_after=kill_after)
    replaced = {o.split("=", 1)[0] for o in extra}  # env=... / oracle=... replace the case's own
    cfg = compose_config([*COMMON, *(o for o in overrides if o.split("=", 1)[0] not in replaced),
                    f"env.train.total_frames={total or default_total}", f"state_interval={interval}",
                    f"out={out}", *extra])
    recorder.best = script.main(cfg)
    return recorder


def _steps_until(algo, frames):
    """The update index (gradient step, or PPO batch) of the last update at ``frames``."""
    overrides = dict(o.split("=", 1) for o in CASES[algo][0])
    if algo == "ppo":
        return frames // (int(overrides["oracle.num_envs"]) * int(overrides["oracle.rollout_steps"])) - 1
    return int((frames - int(overrides["oracle.init_random_frames"])) * float(overrides["oracle.utd"]))


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """Each algorithm's run without interruption (computed on first use)."""
    cache = {}

    def get(algo):
        if algo not in cache:
            with pytest.MonkeyPatch.context() as mp:
                cache[algo] = _run(algo, tmp_path_factory.mktemp(algo) / "o.pt", mp)
        return cache[algo]

    return get


@pytest.mark.parametrize("algo", sorted(CASES))
def test_an_interrupted_run_resumes_where_it_stopped(algo, uninterrupted, tmp_path, monkeypatch):
    full, (_, total, frames_at_kill, interval) = uninterrupted(algo), CASES[algo]
    out = tmp_path / "o.pt"
    last = _steps_until(algo, frames_at_kill)
    with pytest.raises(Interrupted):  # killed in the first update after the state at frames_at_kill
        _run(algo, out, monkeypatch, kill_after=last)
    saved = torch.load(training_state_path(out), weights_only=True)
    assert saved["progress"]["frames"] == frames_at_kill and frames_at_kill % interval == 0
    # the state at the interruption is the uninterrupted run's state at those frames, to the bit
    (full_at_kill,) = [s for s in full.states if s["progress"]["frames"] == frames_at_kill]
    _assert_same(saved, full_at_kill)

    resumed = _run(algo, out, monkeypatch, "resume=true")
    step, loss_state, optimizers = resumed.first
    assert step == last + 1  # the counters go on
    _assert_same(loss_state, saved["learner"]["loss"], "first update's networks")
    _assert_same(optimizers, saved["learner"]["optimizers"], "first update's optimisers")
    # torch's random stream (exploration noise, replay sampling, minibatch order) goes on as if
    # there had been no interruption
    assert set(resumed.rng) == set(full.rng) - set(range(last + 1)) and resumed.rng
    for k, rng in resumed.rng.items():
        assert torch.equal(rng, full.rng[k]), f"update {k}"

    end, full_end = resumed.states[-1], full.states[-1]
    assert end["progress"] == full_end["progress"] and end["progress"]["frames"] >= total
    assert [f for f, _ in end["keeper"]["history"]] == [f for f, _ in full_end["keeper"]["history"]]
    n_before = sum(f <= frames_at_kill for f, _ in saved["keeper"]["history"])
    assert end["keeper"]["history"][:n_before] == saved["keeper"]["history"]
    for name, opt in end["learner"]["optimizers"].items():
        ref = full_end["learner"]["optimizers"][name]
        assert [float(s["step"]) for s in opt["state"].values()] == \
               [float(s["step"]) for s in ref["state"].values()], name
        assert [g["lr"] for g in opt["param_groups"]] == [g["lr"] for g in ref["param_groups"]]  # PPO anneals
    if algo == "ppo":
        assert "replay" not in end["learner"]
    else:
        replay, ref = end["learner"]["replay"], full_end["learner"]["replay"]
        assert replay["writer"] == ref["writer"]
        n = len(saved["learner"]["replay"]["transitions"]["observation"])
        for key, rows in replay["transitions"].items():
            assert rows.shape == ref["transitions"][key].shape, key
            assert torch.equal(rows[:n], saved["learner"]["replay"]["transitions"][key]), key
    exploration = {k: v for k, v in end["learner"]["policy"].items() if k.endswith((".eps", ".sigma"))}
    _assert_same(exploration, {k: full_end["learner"]["policy"][k] for k in exploration})
    assert load_checkpoint(out)["metadata"]["eval_return_mean"] == pytest.approx(resumed.best)


def test_a_finished_run_is_extended_by_a_larger_total(uninterrupted, tmp_path, monkeypatch):
    full, out, (_, _, shorter, _) = uninterrupted("td3"), tmp_path / "o.pt", CASES["td3"]
    first = _run("td3", out, monkeypatch, total=shorter)
    assert first.states[-1]["progress"]["frames"] == shorter
    again = _run("td3", out, monkeypatch, "resume=true", total=shorter)  # nothing left to do
    assert again.first is None and again.best == first.best and not again.states
    extended = _run("td3", out, monkeypatch, "resume=true")
    assert extended.first[0] == _steps_until("td3", shorter) + 1
    # the shorter run evaluated at its end (off the eval_interval grid); the schedule is the grid again
    end, full_end = extended.states[-1], full.states[-1]
    assert end["progress"] == full_end["progress"]
    assert [f for f, _ in end["keeper"]["history"]] == sorted({shorter, *(f for f, _ in full_end["keeper"]["history"])})
    assert extended.rng and all(torch.equal(rng, full.rng[k]) for k, rng in extended.rng.items())


def test_resume_without_a_state_starts_afresh(uninterrupted, tmp_path, monkeypatch, caplog):
    out = tmp_path / "o.pt"
    with caplog.at_level(logging.INFO, logger="train_oracle"):
        run = _run("td3", out, monkeypatch, "resume=true")
    assert "no training state" in caplog.text and "starting afresh" in caplog.text
    assert run.best == uninterrupted("td3").best
    _assert_same(run.states[-1], uninterrupted("td3").states[-1])


@pytest.fixture
def td3_state(uninterrupted, tmp_path):
    """A copy of the uninterrupted TD3 run's final state at ``tmp_path / "o.state.pt"``."""
    path = training_state_path(tmp_path / "o.pt")
    (source,) = Path(uninterrupted("td3").states[-1]["keeper"]["best_path"]).parent.glob("*.state.pt")
    shutil.copy(source, path)
    return path


@pytest.mark.parametrize(
    "overrides, match",
    [
        (["oracle=sac"], "algorithm='td3' there, 'sac' now. Resume it with oracle=td3"),
        (["env=mountaincar_continuous"], "env='pendulum' there, 'mountaincar_continuous' now. Resume it with "
                                         "env=pendulum"),
        (["seed=4"], "seed=3 there, 4 now. Resume it with seed=3"),
        (["backend=gym"], "backend='auto' there, 'gym' now. Resume it with backend=auto"),
        (["oracle.hidden=[32]"], r"hidden=\[16\] there, \[32\] now. Resume it with oracle.hidden=\[16\]"),
        (["env.train.eval_episodes=2"], "Resume it with env.train.eval_episodes=1"),
    ],
)
def test_a_state_of_another_run_is_refused(overrides, match, td3_state, monkeypatch):
    before = td3_state.read_bytes()
    with pytest.raises(ValueError, match=match) as err:
        _run("td3", td3_state.parent / "o.pt", monkeypatch, "resume=true", *overrides)
    assert "resume=false" in str(err.value)
    assert td3_state.read_bytes() == before


def _truncate(path):
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _checkpoint_instead(path):
    save_checkpoint(path, OracleNet(3, 1, hidden=(4,)), env="pendulum", algorithm="td3", metadata={})


@pytest.mark.parametrize(
    "damage, match",
    [
        (_truncate, "not a readable training state: it is a damaged or truncated torch.save file"),
        (lambda p: p.write_text("not a torch file"), "not a readable training state: it is not a torch.save"),
        (_checkpoint_instead, "not a training state of examples/train_oracle.py"),
    ],
)
def test_a_damaged_state_is_refused(damage, match, td3_state, monkeypatch):
    damage(td3_state)
    with pytest.raises(ValueError, match=match):
        _run("td3", td3_state.parent / "o.pt", monkeypatch, "resume=true")


def test_a_state_larger_than_the_config_can_write_is_refused_before_reading(td3_state, monkeypatch):
    script = load_script()
    script.max_state_bytes = lambda spec, hp: 1000
    monkeypatch.setattr(torch, "load", lambda *a, **k: pytest.fail("read an oversized state"))
    cfg = compose_config([*COMMON, *CASES["td3"][0], "env.train.total_frames=600", "resume=true",
                    f"out={td3_state.parent / 'o.pt'}"])
    with pytest.raises(ValueError, match="more than the 1,000 bytes a training state"):
        script.main(cfg)


def test_the_real_bound_admits_the_largest_state_of_its_config():
    spec = train_oracle_utils.get_spec("half_cheetah")
    hp = {"hidden": (256, 256), "buffer_size": 1_000_000}
    row_bytes = (2 * spec.observation_dim + spec.action_dim) * 4 + 4 + 2  # float32 obs, action, reward; 2 flags
    assert train_oracle_utils.max_state_bytes(spec, hp) > 1_000_000 * row_bytes + 64 * 1024 ** 2


def test_a_write_killed_midway_leaves_the_previous_state(td3_state, uninterrupted, monkeypatch):
    before = td3_state.read_bytes()
    config = uninterrupted("td3").states[-1]["config"]
    state = TrainingState.load(td3_state, config, max_bytes=1 << 30)

    def dies_midway(obj, f, *args, **kwargs):
        f.write(before[:100])
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, "save", dies_midway)
    with pytest.raises(KeyboardInterrupt):
        state.save(td3_state)
    assert td3_state.read_bytes() == before
    assert [p.name for p in td3_state.parent.iterdir()] == [td3_state.name]


def test_a_resumed_keeper_whose_best_checkpoint_is_gone_writes_a_new_one(tmp_path, caplog):
    keeper = train_oracle_utils.CheckpointKeeper(OracleNet(3, 1, hidden=(4,)), "pendulum", "td3",
                                                 tmp_path / "o.pt", episodes=1, seed=0)
    with caplog.at_level(logging.WARNING, logger="train_oracle"):
        keeper.load_state_dict({"best": -150.0, "best_path": str(tmp_path / "gone.pt"),
                                "history": [[1000, -150.0]]})
    assert "is gone" in caplog.text
    assert (keeper.best, keeper.best_path, keeper.history) == (float("-inf"), None, [(1000, -150.0)])
