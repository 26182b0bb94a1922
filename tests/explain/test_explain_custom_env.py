"""Explaining runs on envs outside the registry: the env rebuilt from the summary's gymnasium id
(checked first), the user's oracle or none, the names the tree was fitted with."""

from __future__ import annotations

import json
import logging
import os
import re
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from explain_reference import assert_inert_markdown
from tensordict.nn import TensorDictModule
from torch import nn

from torchrl_trees import distill
from torchrl_trees._io import UntrustedInputError
from torchrl_trees.collectors import EpsOptions
from torchrl_trees.envs import resolve_env
from torchrl_trees.explain import explain_run, load_run
from torchrl_trees.modules import ObliqueTree
from torchrl_trees.oracles import from_sb3

ROOT = Path(__file__).resolve().parents[2]
A2C = ROOT / "tests" / "data" / "a2c_cartpole.zip"
FIGURES = {"decision_surface", "tree", "distance", "sensitivity", "disagreement", "importance"}
FEATURES = ("cart position", "cart velocity", "pole angle", "pole angular velocity")
ACTIONS = ("push left", "push right")
FAST = dict(resolution=12, sensitivity_step=50, tensorboard=False, progress=False)
QUICK = dict(depth=2, n_trees=2, eval_episodes=2, final_episodes=0, progress=False)


def save(result, directory: Path, oracle: dict | None) -> Path:
    """``result`` as the Hydra job leaves it: its files, and the oracle section of its config."""
    if oracle is not None:
        result.config["oracle"] = oracle
    result.save(directory)
    return directory


@pytest.fixture(scope="module")
def cartpole_v0(tmp_path_factory):
    """A run on the custom id CartPole-v0 (not the registry's CartPole-v1), with named features, the
    SB3 fixture as its oracle (named outside the run directory, as `oracle.path=...` records it)."""
    env = resolve_env("CartPole-v0", feature_names=FEATURES, action_names=ACTIONS)
    result = distill(from_sb3(A2C, env=env), env, sampler=EpsOptions(n_samples=400), test_episodes=4, **QUICK)
    summary = result.summary()
    assert summary["env"] == "CartPole-v0" and summary["config"]["env_spec"]["gym_id"] == "CartPole-v0"
    return save(result, tmp_path_factory.mktemp("run"), {"algorithm": "sb3", "path": str(A2C)})


def edited(run_dir: Path, tmp_path: Path, **config) -> Path:
    """A copy of ``run_dir`` whose summary's ``config`` sections are replaced by ``config``."""
    copy = tmp_path / "copy"
    copy.mkdir()
    for name in ("tree.pt", "summary.json"):
        (copy / name).write_bytes((run_dir / name).read_bytes())
    summary = json.loads((copy / "summary.json").read_text())
    summary["config"].update(config)
    (copy / "summary.json").write_text(json.dumps(summary))
    return copy


def slice_caption(text: str) -> str:
    return re.search(r"\(slice: (.*?) \(median of the visited states", text)[1]


def top_two(tree: ObliqueTree) -> set[str]:
    """The two features of the largest |w| at the first real split: the default surface axes."""
    k = next(k for k in range(tree.n_nodes) if bool((tree.weight[k] != 0).any()))
    order = torch.argsort(tree.weight[k].abs(), descending=True, stable=True)
    return {tree.feature_names[int(i)] for i in order[:2]}


def test_a_custom_run_without_its_oracle_says_what_to_pass(cartpole_v0, tmp_path):
    with pytest.raises(UntrustedInputError) as err:
        load_run(cartpole_v0)
    message = str(err.value)
    assert f"'config.oracle.path' names {str(A2C)!r}, outside the run directory" in message
    assert f"explain_run(run_dir, oracle={str(A2C)!r})" in message
    assert f"`torchrl-trees explain run_dir={cartpole_v0} oracle_path={str(A2C)!r}`" in message
    assert "oracle=False" in message
    no_path = edited(cartpole_v0, tmp_path, oracle={"algorithm": "sb3", "path": None})
    with pytest.raises(ValueError, match=r"an SB3 model but the summary names no oracle path \(config\.oracle\.path\)"
                                         r"; pass it yourself: explain_run\(run_dir, oracle=PATH\)"):
        load_run(no_path)
    (tmp_path / "copy" / "summary.json").write_text(
        (tmp_path / "copy" / "summary.json").read_text().replace('"sb3"', '"ppo"'))
    with pytest.raises(ValueError, match=r"'CartPole-v0' is not in the registry, so it has no shipped oracle.*"
                                         r"oracle_path=PATH"):
        load_run(no_path)


def test_a_custom_run_is_explained_with_its_own_test_returns_and_names(cartpole_v0):
    result = explain_run(cartpole_v0, oracle=A2C, **FAST)
    assert set(result.figures) == FIGURES
    text = result.markdown.read_text()
    summary = json.loads((cartpole_v0 / "summary.json").read_text())
    # the distillation's own test (same env rebuilt from the id, same test seed): the same returns
    assert (f"Tree: mean return **{summary['test_return_mean']:.2f}** over 4 test episodes; oracle (SB3-A2C) "
            f"**{summary['oracle_return']:.2f}** on the same episodes; solved at 195.") in text
    assert text.startswith("# CartPole-v0: EPS+OPCT tree of depth 2, seed 0")
    tree = ObliqueTree.load(cartpole_v0 / "tree.pt")
    # the surfaces are over the root's two largest |w|; the other two features are held
    held = slice_caption(text)
    assert {name.split(" = ")[0] for name in held.split(", ")} == set(FEATURES) - top_two(tree)
    assert f"| node | {' | '.join(FEATURES)} |" in text  # the importance table, by name
    assert "action = 0 (push left)" in text and "obs_" not in text and "action_0" not in text
    assert tree.to_python().rstrip() in text


def test_without_the_oracle_and_on_a_chosen_pair(cartpole_v0, tmp_path):
    run_dir = edited(cartpole_v0, tmp_path)
    result = explain_run(run_dir, oracle=False, features=[FEATURES[3], FEATURES[0]], **FAST)
    assert set(result.figures) == FIGURES - {"disagreement"}
    assert not (run_dir / "explain" / "disagreement.png").exists()
    text = result.markdown.read_text()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert f"mean return **{summary['test_return_mean']:.2f}** over 4 test episodes; no oracle;" in text
    assert "Explained without the oracle (`oracle=False`" in text
    assert "## Where tree and oracle disagree" not in text and "## Visits per node" in text
    n = ObliqueTree.load(run_dir / "tree.pt").n_parameters()
    assert f"| model | parameters |\n|---|---|\n| tree (depth 2, D = 4) | {n} |\n\n" in text  # no oracle row
    assert {name.split(" = ")[0] for name in slice_caption(text).split(", ")} == {FEATURES[1], FEATURES[2]}


HOSTILE = ("<script>|`x`", "# h ![](http://evil.example/x.png)", "``` $x^$", "[l](http://evil.example)")


def test_hostile_names_from_resolve_env_reach_explain_md_inert(tmp_path):
    env = resolve_env("CartPole-v0", feature_names=HOSTILE, action_names=["a|b", "<img src=x>"])
    result = distill(from_sb3(A2C, env=env), env, sampler=EpsOptions(n_samples=300), test_episodes=2, **QUICK)
    run_dir = save(result, tmp_path / "run", None)
    text = explain_run(run_dir, oracle=from_sb3(A2C, env=env), **FAST).markdown.read_text()
    assert_inert_markdown(text, re.compile(r"#{1,2} (CartPole-v0: EPS\+OPCT tree of depth 2, seed 0$|"
                                           r"Decision surfaces$|The tree$|Distance to the hyperplanes$|"
                                           r"Sensitivity$|Compactness$|Where tree and oracle disagree$|"
                                           r"Feature importance$|Cost$)"))
    assert "&lt;script&gt;" in text  # the names are there, escaped


# ---------------------------------------------------------------------------------------------------
# toy gymnasium envs registered here: many discrete actions, an unbounded continuous action


class ManyActions(gym.Env):
    """3 observations drifting by the action (one of 10); reward -|x|; done when |x_0| > 2."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)
    action_space = gym.spaces.Discrete(10)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = self.np_random.uniform(-1, 1, 3).astype(np.float32)
        return self.x.copy(), {}

    def step(self, action):
        self.x = self.x + np.float32(0.05 * (int(action) - 4.5)) * np.array([1, -1, 0.5], np.float32)
        return self.x.copy(), -float(np.abs(self.x).sum()), bool(abs(self.x[0]) > 2), False, {}


class Unbounded(gym.Env):
    """2 observations pushed by an unbounded 2-D action; reward -|x|."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    action_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        return self.x.copy(), {}

    def step(self, action):
        self.x = (self.x + 0.1 * np.asarray(action, np.float32)).astype(np.float32)
        return self.x.copy(), -float(np.abs(self.x).sum()), False, False, {}


for env_id, cls in (("TorchrlTreesToyMany-v0", ManyActions), ("TorchrlTreesToyUnbounded-v0", Unbounded)):
    if env_id not in gym.registry:
        gym.register(id=env_id, entry_point=cls, max_episode_steps=25)


class Argmax(nn.Module):
    def __init__(self, linear: nn.Linear):
        super().__init__()
        self.linear = linear

    def forward(self, x):
        return self.linear(x).argmax(-1)


def linear_oracle(d: int, k: int, discrete: bool) -> TensorDictModule:
    torch.manual_seed(0)
    net = Argmax(nn.Linear(d, k)) if discrete else nn.Linear(d, k)
    return TensorDictModule(net, in_keys=["observation"], out_keys=["action"])


@pytest.mark.parametrize(("env_id", "d", "k", "discrete"), [("TorchrlTreesToyMany-v0", 3, 10, True),
                                                           ("TorchrlTreesToyUnbounded-v0", 2, 2, False)])
def test_any_gymnasium_id_resolve_env_takes_is_explained(tmp_path, env_id, d, k, discrete):
    oracle = linear_oracle(d, k, discrete)
    result = distill(oracle, env_id, sampler=EpsOptions(n_samples=300), test_episodes=3, **QUICK)
    run_dir = save(result, tmp_path / "run", {"algorithm": "ppo", "path": None})
    summary = json.loads((run_dir / "summary.json").read_text())
    explained = explain_run(run_dir, oracle=oracle, **FAST)
    assert set(explained.figures) == FIGURES
    text = explained.markdown.read_text()
    assert (f"mean return **{summary['test_return_mean']:.2f}** over 3 test episodes; oracle (ORACLE) "
            f"**{summary['oracle_return']:.2f}** on the same episodes; no solved threshold.") in text
    alone = explain_run(run_dir, oracle=False, **FAST)
    assert set(alone.figures) == FIGURES - {"disagreement"}


# ---------------------------------------------------------------------------------------------------
# the env fields of a summary are untrusted input


@pytest.mark.parametrize(("env_spec", "message"), [
    ({"gym_id": "torchrl_trees_evil_module:CartPole-v0"}, r"'config\.env_spec\.gym_id' must be null or a name "
                                                          r"matching"),
    ({"gym_id": "CartPole-v0; rm -rf ~"}, r"'config\.env_spec\.gym_id' must be null or a name matching"),
    ({"gym_id": "x" * 10_000}, r"'config\.env_spec\.gym_id' must be .*\(10,000 characters\)"),
    ({"max_episode_steps": 10**9}, r"'config\.env_spec\.max_episode_steps' must be null or an integer in "
                                   r"1\.\.10000000"),
    ({"max_episode_steps": True}, r"'config\.env_spec\.max_episode_steps' must be null or an integer"),
    ({"max_episode_steps": 0}, r"'config\.env_spec\.max_episode_steps' must be null or an integer"),
    ({"reward_threshold": 1e300}, r"'config\.env_spec\.reward_threshold' must be null or a finite number of "
                                  r"magnitude at most 1e\+12"),
    ({"reward_threshold": "195"}, r"'config\.env_spec\.reward_threshold' must be null or a finite number"),
])
def test_every_env_field_is_checked_before_any_env_is_built(cartpole_v0, tmp_path, monkeypatch, env_spec, message):
    import torchrl_trees.explain.run as run_module

    def never(*args, **kwargs):
        raise AssertionError("resolve_env was called")

    monkeypatch.setattr(run_module, "resolve_env", never)
    spec = {"gym_id": "CartPole-v0", "max_episode_steps": 200, "reward_threshold": 195.0, **env_spec}
    with pytest.raises(UntrustedInputError, match=message) as err:
        load_run(edited(cartpole_v0, tmp_path, env_spec=spec))
    assert "summary.json" in str(err.value) and len(str(err.value)) < 1000
    assert "torchrl_trees_evil_module" not in sys.modules


def test_an_env_the_summary_cannot_rebuild_says_what_to_pass(cartpole_v0, tmp_path):
    run_dir = edited(cartpole_v0, tmp_path, env_spec={"gym_id": "NoSuchEnvAnywhere-v0", "max_episode_steps": 200})
    with pytest.raises(ValueError, match=r"the gymnasium id 'NoSuchEnvAnywhere-v0', which is not registered in "
                                         r"this process; import the package that registers it.*env="):
        load_run(run_dir, oracle=False)
    summary = json.loads((run_dir / "summary.json").read_text())
    summary["config"]["env_spec"]["gym_id"] = None
    (run_dir / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(ValueError, match=r"'CartPole-v0' has no gymnasium id .*explain_run\(run_dir, env=\.\.\.\)"):
        load_run(run_dir, oracle=False)
    run = load_run(run_dir, oracle=False, env="CartPole-v0")  # the caller's env replaces the summary's
    assert run.spec.gym_id == "CartPole-v0" and run.spec.observation_names == FEATURES and run.oracle is None


def test_a_tree_of_other_actions_or_with_unusable_names_is_caught(cartpole_v0, tmp_path, caplog):
    run_dir = edited(cartpole_v0, tmp_path)
    ObliqueTree(torch.ones(1, 4), torch.zeros(1), torch.zeros(2, 1), kind="regression").save(run_dir / "tree.pt")
    with pytest.raises(ValueError, match=r"the tree is a regression tree of 1 outputs, but CartPole-v0 has 2 "
                                         r"discrete actions"):
        load_run(run_dir, oracle=False)
    ObliqueTree(torch.ones(1, 4), torch.zeros(1), torch.eye(2), feature_names=["a", "a", "b", "c"],
                action_names=["l", "r"]).save(run_dir / "tree.pt")
    with caplog.at_level(logging.WARNING, logger="torchrl_trees.explain.run"):
        run = load_run(run_dir, oracle=False)
    assert run.spec.observation_names == tuple(f"obs_{i}" for i in range(4))  # duplicates: the env's own
    assert run.spec.action_names == ("l", "r")
    assert "feature_names do not fit CartPole-v0" in caplog.text


@pytest.mark.slow  # the Python API's tests above cover what it explains; this is the scripts' plumbing
def test_the_scripts_distil_and_explain_a_custom_env(tmp_path):
    """The user's flow: examples/iter.py env=custom ... oracle=sb3, then examples/explain.py."""
    env = dict(os.environ, PYTHONWARNINGS="ignore", OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    run_dir = tmp_path / "run"

    def script(name, *args):
        return subprocess.run([sys.executable, str(ROOT / "examples" / name), *args], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=600)

    proc = script("iter.py", "env=custom", "env.id=CartPole-v0", "oracle=sb3", f"oracle.path={A2C}",
                  "experiment=quick", "logger=none", "depth=2", f"hydra.run.dir={run_dir}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    explain = ("resolution=10", "sensitivity_step=100", "tensorboard=false", "progress=false")
    proc = script("explain.py", f"run_dir={run_dir}", *explain)
    assert proc.returncode != 0 and f"oracle_path={str(A2C)!r}" in proc.stderr
    proc = script("explain.py", f"run_dir={run_dir}", *explain, f"oracle_path={A2C}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    text = (run_dir / "explain" / "explain.md").read_text()
    assert f"Tree: mean return **{summary['test_return_mean']:.2f}** over 4 test episodes; oracle (SB3-A2C)" in text
    assert {Path(p).stem for p in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)} == FIGURES


def test_the_command_line_passes_the_oracle_as_oracle_path():
    """``oracle=`` on the command line names the distillation's config group: the key is ``oracle_path``."""
    from hydra import compose, initialize_config_dir

    from torchrl_trees.experiment import CONF_DIR

    with initialize_config_dir(str(CONF_DIR), version_base=None):
        assert compose("explain", overrides=["run_dir=x"]).oracle is None
        assert compose("explain", overrides=["run_dir=x", "oracle_path=false"]).oracle is False
        assert compose("explain", overrides=["run_dir=x", f"oracle_path={A2C}"]).oracle == str(A2C)


def test_explain_runs_on_the_backend_the_run_recorded(cartpole_v0, tmp_path, monkeypatch):
    import importlib

    report = importlib.import_module("torchrl_trees.explain.report")
    sens = importlib.import_module("torchrl_trees.explain.sensitivity")  # the package re-exports a function

    seen = []

    def spy(real):
        def evaluate(*args, backend="auto", **kwargs):
            seen.append(backend)
            return real(*args, backend="auto", **kwargs)  # envpool has no CartPole-v0: run it as before
        return evaluate

    monkeypatch.setattr(report, "evaluate", spy(report.evaluate))
    monkeypatch.setattr(sens, "evaluate", spy(sens.evaluate))
    run = edited(cartpole_v0, tmp_path, backend="envpool",  # and `oracle.obs_normalization=false`
                 oracle={"algorithm": "sb3", "path": str(A2C), "obs_normalization": False})
    assert load_run(run, oracle=A2C).backend == "envpool"
    explain_run(run, oracle=A2C, **FAST)
    assert seen and set(seen) == {"envpool"}  # tree, oracle and every sensitivity variant
    bogus = tmp_path / "bogus"
    bogus.mkdir()
    with pytest.raises(UntrustedInputError, match=r"config\.backend"):
        load_run(edited(cartpole_v0, bogus, backend="os.system"))
