"""``resolve_env(..., feature_names=, action_names=)``: checked, and carried into the fitted tree, its
file, its rules and every export (escaped there, whatever they hold)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_trees import distill
from torchrl_trees.collectors import EpsOptions
from torchrl_trees.envs import ENVS, resolve_env
from torchrl_trees.envs.factory import DEFAULT_NAMES
from torchrl_trees.modules import ObliqueTree, TreePolicy
from torchrl_trees.oracles import from_sb3, load_oracle
from torchrl_trees.rollout import evaluate

DATA = Path(__file__).resolve().parents[1] / "data"
QUICK = dict(depth=2, n_trees=2, eval_episodes=2, test_episodes=2, final_episodes=0, evaluate_oracle=False,
             progress=False)
FEATURES = ("cart position", "cart velocity", "pole angle", "pole angular velocity")
ACTIONS = ("push cart left", "push cart right")


def distilled(env):
    """A tiny distillation of the SB3 CartPole fixture on ``env`` (a CartPole-v0 resolved with names)."""
    return distill(from_sb3(DATA / "a2c_cartpole.zip", env=env), env, sampler=EpsOptions(n_samples=400),
                   **QUICK)


def names_in_rules(text: str) -> set[str]:
    """The feature names of ``to_text`` rules (terms ``[coef*]name``) and the action names in parentheses."""
    found = set()
    for line in text.splitlines():
        line = line.strip()
        if line.startswith("if "):
            lhs = line[3:].rsplit(" <= ", 1)[0].rsplit(" >= ", 1)[0]
            for term in re.split(r" [+-] ", lhs.lstrip("-")):
                found.add(re.sub(r"^[0-9.e+-]+\*", "", term))
        elif m := re.fullmatch(r"action = \d+ \((.*)\)", line):
            found.add(m[1])
    return found


def test_names_reach_the_tree_its_file_its_rules_and_every_export(tmp_path):
    env = resolve_env("CartPole-v0", feature_names=list(FEATURES), action_names=list(ACTIONS))
    assert env.kind == "gym" and env.spec.observation_names == FEATURES and env.spec.action_names == ACTIONS
    result = distilled(env)
    tree = result.tree
    assert (tree.feature_names, tree.action_names) == (FEATURES, ACTIONS)
    result.save(tmp_path)
    loaded = ObliqueTree.load(tmp_path / "tree.pt")
    assert (loaded.feature_names, loaded.action_names) == (FEATURES, ACTIONS)
    text = (tmp_path / "tree.txt").read_text()
    used = names_in_rules(text)
    assert used and used <= set(FEATURES) | set(ACTIONS) and used & set(FEATURES) and used & set(ACTIONS)
    assert "obs_" not in text and "action_" not in text
    code = tree.to_python()
    assert f"({', '.join(FEATURES)})" in ast.get_docstring(ast.parse(code).body[0])
    dot = tree.to_dot()
    assert any(name in dot for name in FEATURES) and "push cart" in dot and "obs_" not in dot
    # the names do not change what the tree does: the same returns as on the unnamed env
    plain = resolve_env("CartPole-v0")
    named_returns = evaluate(TreePolicy(tree, env), env, episodes=3, seed=7, progress=False).returns
    plain_returns = evaluate(TreePolicy(tree, plain), plain, episodes=3, seed=7, progress=False).returns
    assert torch.equal(named_returns, plain_returns)


def test_a_renamed_registry_env_stays_the_fast_registry_env():
    names = ["position", "speed", "angle", "spin"]
    env = resolve_env("cartpole", feature_names=names)
    assert env.kind == "registry" and env.spec.registered and env.spec.name == "cartpole"
    assert env.spec.observation_names == tuple(names) and env.spec.action_names == ENVS["cartpole"].action_names
    assert ENVS["cartpole"].observation_names == ("x", "x_dot", "theta", "theta_dot")  # the registry is untouched
    assert resolve_env(env.spec).spec == env.spec  # an EnvSpec keeps its names
    result = distill(load_oracle("cartpole"), env, sampler=EpsOptions(n_samples=300), **QUICK)
    assert result.tree.feature_names == tuple(names)
    assert result.summary()["env"] == "cartpole" and "env_spec" not in result.summary()["config"]
    renamed = evaluate(TreePolicy(result.tree, env), env, episodes=3, seed=1, progress=False).returns
    assert torch.equal(renamed, evaluate(TreePolicy(result.tree, "cartpole"), "cartpole", episodes=3, seed=1,
                                         progress=False).returns)


def test_with_names_renames_a_copy():
    env = resolve_env("Pendulum-v1")
    renamed = env.with_names(["c", "s", "w"], ["motor"])
    assert renamed.spec.observation_names == ("c", "s", "w") and renamed.spec.action_names == ("motor",)
    assert env.spec.observation_names == ENVS["pendulum"].observation_names
    assert resolve_env(env, action_names=["motor"]).spec == renamed.with_names(["cos_theta", "sin_theta",
                                                                                 "theta_dot"]).spec
    assert env.with_names() is env and env.with_names(list(env.spec.observation_names)) is env
    with pytest.raises(ValueError, match="already resolved"):
        resolve_env(env, reward_threshold=1.0, feature_names=["c", "s", "w"])


def test_continuous_action_names_count_the_action_dimensions():
    spec = resolve_env("LunarLanderContinuous-v3").spec
    # the documented defaults: LunarLander's observations; gymnasium's "throttle of the main engine"
    # and "of the lateral boosters" for the two action coordinates
    assert spec.observation_names == ENVS["lunarlander"].observation_names
    assert spec.action_names == ("main engine", "lateral boosters")
    assert resolve_env("LunarLanderContinuous-v3", action_names=["main", "side"]).spec.action_names == ("main", "side")
    with pytest.raises(ValueError, match=r"lunarlander_continuous: 4 action_names for 2 dimensions of its "
                                         r"continuous action; pass one name per dimension \(now: main engine, "):
        resolve_env("LunarLanderContinuous-v3", action_names=["a", "b", "c", "d"])
    with pytest.raises(ValueError, match=r"pendulum: 2 action_names for 1 dimension of its continuous action"):
        resolve_env("pendulum", action_names=["a", "b"])
    with pytest.raises(ValueError, match=r"mountaincar: 2 action_names for 3 discrete actions; pass one name "
                                         r"per action \(now: accelerate left, "):
        resolve_env("mountaincar", action_names=["left", "right"])


class Box11(gym.Env):
    """An env whose spec says Hopper-v5 (without MuJoCo), of ``d`` observations and 3 actions."""

    action_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)

    def __init__(self, d: int):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (d,), np.float64)
        self.spec = gym.envs.registration.EnvSpec("Hopper-v5", entry_point=None, max_episode_steps=10)


def test_documented_names_apply_only_to_the_documented_sizes():
    assert resolve_env(Box11(11)).spec.observation_names == DEFAULT_NAMES["Hopper-v5"][0]
    assert resolve_env(Box11(11)).spec.action_names == ("thigh torque", "leg torque", "foot torque")
    # exclude_current_positions_from_observation=False: 12 observations, which the table does not name
    assert resolve_env(Box11(12)).spec.observation_names == tuple(f"obs_{i}" for i in range(12))
    assert resolve_env(Box11(12), feature_names=[f"f{i}" for i in range(12)]).spec.observation_names[-1] == "f11"
    for gym_id, (features, actions) in DEFAULT_NAMES.items():
        assert len(set(features)) == len(features) and len(set(actions)) == len(actions), gym_id


@pytest.mark.parametrize(("names", "message"), [
    (dict(feature_names=["a", "b", "c"]), r"cartpole: 3 feature_names for 4 observation dimensions; pass one name "
                                          r"per dimension \(now: x, x_dot, theta, theta_dot\)"),
    (dict(feature_names="abcd"), r"feature_names must be a list of strings, got str 'abcd'; pass feature_names="),
    (dict(feature_names={"a", "b", "c", "d"}), r"feature_names must be a list of strings, got set"),
    (dict(feature_names=["a", "b", "c", 4]), r"feature_names\[3\] is int 4, not a string"),
    (dict(feature_names=["a", "b", "a", "d"]), r"feature_names\[0\] and feature_names\[2\] are both 'a'; names "
                                               r"must be distinct"),
    (dict(feature_names=["a", " ", "c", "d"]), r"feature_names\[1\] is ' ', an empty name"),
    (dict(feature_names=["a", "b", "c", "d" * 300]), r"feature_names\[3\] is 300 characters long, more than the 256"),
    (dict(feature_names=["a", "b\nc", "c", "d"]), r"feature_names\[1\] = 'b\\nc' holds the control character"),
    (dict(feature_names=["a", "b\u202e", "c", "d"]), r"\(U\+202E\); names may not hold line breaks"),
    (dict(action_names=["left"]), r"cartpole: 1 action_names for 2 discrete actions; pass one name per action"),
    (dict(action_names=[None, "right"]), r"action_names\[0\] is NoneType None, not a string"),
])
def test_bad_names_are_refused_saying_what_and_how(names, message):
    with pytest.raises(ValueError, match=message) as err:
        resolve_env("cartpole", **names)
    assert len(str(err.value)) < 400


HOSTILE = ('x"""; import os  #', "\\'''\\", 'n9 [label="evil"]; n0 -> n9', "<script>|`a`|</script>")


def test_hostile_names_stay_inert_in_the_text_dot_and_python_exports():
    env = resolve_env("CartPole-v0", feature_names=HOSTILE, action_names=["a\\b", '"quoted"'])
    tree = distilled(env).tree
    assert tree.feature_names == HOSTILE
    # Python: one function and nothing else; its docstring lists the names as they are
    code = tree.to_python()
    module = ast.parse(code)
    assert [type(node).__name__ for node in module.body] == ["FunctionDef"]
    assert all(name in ast.get_docstring(module.body[0]) for name in HOSTILE)
    namespace: dict = {}
    exec(compile(module, "<tree>", "exec"), namespace)  # the point: it defines policy and nothing else
    assert set(namespace) == {"__builtins__", "policy"}
    x = torch.randn(50, 4)
    expected = TreePolicy(tree, env)(TensorDict(observation=x, batch_size=[50]))["action"].tolist()
    assert [namespace["policy"](row.tolist()) for row in x] == expected
    # DOT: every line is a node, an edge or the frame; each label one quoted string
    label = r'"(?:[^"\\]|\\.)*"'
    lines = tree.to_dot().splitlines()
    assert lines[:2] == ["digraph tree {", '  node [shape=box, fontname="Helvetica", fontsize=10];'] and lines[-1] == "}"
    for line in lines[2:-1]:
        assert re.fullmatch(rf'  n\d+ \[label={label}(, style="rounded,filled", fillcolor="#dde8f5")?\];'
                            r'|  n\d+ -> n\d+ \[label="(yes|no)"\];', line), line
    nodes = [line for line in lines if re.match(r"  n\d+ \[", line)]
    edges = [line for line in lines if re.fullmatch(r'  n\d+ -> n\d+ \[label="(yes|no)"\];', line)]
    assert len(nodes) == len(edges) + 1  # a tree: one edge into every node but the top
    # text: one if/else/action per line, nothing else
    for line in tree.to_text().splitlines():
        assert re.fullmatch(r"( {4})*(if .* <= [^ ]+:|if .* >= [^ ]+:|else:|action = \d+ \(.*\))", line), line


@pytest.mark.parametrize("gym_id", sorted((
    "LunarLanderContinuous-v3", "BipedalWalker-v3", "InvertedPendulum-v5", "InvertedDoublePendulum-v5",
    "Swimmer-v5", "Hopper-v5", "HalfCheetah-v5", "Walker2d-v5")))
def test_documented_names_fit_the_real_env(gym_id):
    # The sizes of gymnasium's own env (the reference), not of the table: a wrong count would silently
    # fall back to obs_i.
    import gymnasium as gym

    from torchrl_trees.envs import resolve_env
    from torchrl_trees.envs.factory import DEFAULT_NAMES

    if "-v5" in gym_id:
        pytest.importorskip("mujoco", reason="MuJoCo tasks need gymnasium[mujoco]")
    env = gym.make(gym_id)
    features, actions = DEFAULT_NAMES[gym_id]
    assert len(features) == env.observation_space.shape[0] and len(actions) == env.action_space.shape[0]
    spec = resolve_env(gym_id).spec
    assert spec.observation_names == features and spec.action_names == actions
