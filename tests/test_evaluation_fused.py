"""The fused backend (a tree and an env in one C loop) against gymnasium, the torch envs and itself.

References, independent of the kernel: gymnasium stepped from the same initial states with the
tree walked in numpy (float64 projections, the kernel's rule); the torch envs' ``_dynamics`` step
by step; the torch backend's whole evaluation. Exact where the kernel and the reference compute
the same floats (MountainCar, MountainCarContinuous, CartPole); for the envs whose step calls
``sin``/``cos`` on a state that feeds back (libm's and torch's ``sin`` may differ in the last
float64 bit, and Acrobot and CartPole-SwingUp are chaotic), a bounded share of episodes may end
differently, and their returns must agree in distribution.
"""

import functools
import math
import multiprocessing
import os
import re
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule

from torchrl_trees import ObliqueTree, TreePolicy, evaluate, make_env
from torchrl_trees.envs import ENVS, TORCH_ENVS
from torchrl_trees.native import rollout as _fused
from torchrl_trees.native.build import KernelMismatch, build

pytestmark = pytest.mark.skipif(_fused.load() is None, reason="no C compiler for the fused kernel")

ENV_NAMES = sorted(_fused.ENV_IDS)
#: envs whose float64 trajectories may pick up a last-bit sin/cos difference
LAST_BIT = {"acrobot", "cartpole_swingup", "pendulum"}


#: hand-written depth-2 oblique controllers: (rows of w, thresholds, leaves), nodes breadth-first
CONTROLLERS = {
    # push towards where the pole falls
    "cartpole": ([[0, 0.1, 1, 0.5], [0, 0, 0, 1], [0, 0, 0, 1]], [0, 0.3, -0.3], torch.eye(2)[[0, 1, 0, 1]]),
    # pump energy: push along the velocity
    "mountaincar": ([[0, 1], [1, 0], [1, 0]], [0, -1.0, 0.55], torch.eye(3)[[0, 0, 2, 2]]),
    "mountaincar_continuous": ([[0, 1], [1, 0], [1, 0]], [0, -1.0, 0.55],
                               torch.tensor([[-1.0], [-0.6], [0.9], [3.0]])),  # 3.0 is clipped to 1
    # torque along the angular velocity, another rule near the top
    "pendulum": ([[1, 0, 0], [0, 0, 1], [0, 1, 0.3]], [0.8, 0, 0], torch.tensor([[-2.0], [2.0], [-2.0], [2.0]])),
    # torque against the first link's velocity: pumps energy, swings up in about 80 steps
    "acrobot": ([[0, 0, 0, 0, 1, 0], [0, 0, 0, 0, 0, 1], [0, 0, 0, 0, 0, 1]], [0, -0.5, 0.5],
                torch.eye(3)[[2, 2, 0, 0]]),
    # push along the pole's angular velocity, mind the track's ends
    "cartpole_swingup": ([[0, 0, 0, 0, 1], [1, 0, 0, 0, 0], [1, 0, 0, 0, 0]], [0, -1.5, 1.5],
                         torch.eye(3)[[2, 0, 2, 0]]),
}


def controller(name: str) -> ObliqueTree:
    """A hand-written depth-2 oblique controller for ``name`` (not a fitted tree)."""
    w, t, leaves = CONTROLLERS[name]
    kind = "classification" if ENVS[name].discrete else "regression"
    return ObliqueTree(torch.tensor(w, dtype=torch.float32), torch.tensor(t, dtype=torch.float32),
                       leaves.float(), kind=kind)


def random_tree(name: str, depth: int, seed: int) -> ObliqueTree:
    g = torch.Generator().manual_seed(seed)
    spec = ENVS[name]
    d, n = spec.observation_dim, 2**depth - 1
    k = 1 if not spec.discrete else spec.n_actions
    scale = 3.0 if not spec.discrete else 1.0
    return ObliqueTree(torch.randn(n, d, generator=g), 0.1 * torch.randn(n, generator=g),
                       scale * torch.randn(2**depth, k, generator=g),
                       kind="classification" if spec.discrete else "regression")


def ensemble(name: str) -> ObliqueTree:
    """The controller and five random trees (depths 2-5: every routing depth) as one ensemble."""
    trees = [controller(name).with_depth(5)] + [random_tree(name, d, s).with_depth(5)
                                                for s, d in enumerate((2, 3, 4, 5, 5))]
    return ObliqueTree.stack(trees)


def numpy_action(tree: ObliqueTree, x: np.ndarray, low, high):
    """The tree's action for one float32 observation: numpy node walk with float64 projections."""
    w, t = tree.weight.double().numpy(), tree.threshold.double().numpy()
    node = 0
    while node < tree.n_nodes:
        node = 2 * node + 1 + int(float(np.dot(w[node], x.astype(np.float64))) > t[node])
    leaf = tree.leaf_value[node - tree.n_nodes]
    if tree.kind == "classification":
        return int(leaf.argmax())
    return np.clip(leaf.numpy(), low, high).astype(np.float32)


#: gymnasium's observation of its env's current state
OBSERVE = {
    "acrobot": lambda u: u._get_ob(),
    "cartpole": lambda u: np.asarray(u.state, dtype=np.float32),
    "cartpole_swingup": lambda u: u._obs(),
    "mountaincar": lambda u: np.asarray(u.state, dtype=np.float32),
    "mountaincar_continuous": lambda u: np.asarray(u.state, dtype=np.float32),
    "pendulum": lambda u: u._get_obs(),
}


def gym_episode(name, state, tree):
    """One gymnasium episode (TimeLimit included) from a given initial state: return, length, obs."""
    env = gym.make(ENVS[name].gym_id)
    env.reset(seed=0)
    u = env.unwrapped
    space = env.action_space
    low, high = (space.low, space.high) if isinstance(space, gym.spaces.Box) else (None, None)
    # the reset state in gymnasium's own dtype (float32 for Acrobot, float64 otherwise)
    u.state = np.asarray(state, dtype=np.asarray(u.state).dtype).copy()
    obs = OBSERVE[name](u)
    total, visited = 0.0, []
    while True:
        visited.append(obs)
        obs, r, term, trunc, _ = env.step(numpy_action(tree, obs, low, high))
        total += float(r)
        if term or trunc:
            return total, len(visited), np.stack(visited)


@pytest.mark.cpu_sensitive
@pytest.mark.parametrize("name", ENV_NAMES)
def test_fused_episodes_equal_gymnasium_from_the_same_states(name):
    trees = ensemble(name)
    episodes = 6
    result = evaluate(TreePolicy(trees, make_env(name)), name, episodes=episodes, seed=7, backend="fused")
    init = make_env(name, backend="torch", seed=7).sample_initial_state(episodes)
    same = 0
    for m in range(trees.ensemble_shape[0]):
        for e in range(episodes):
            ret, length, obs = gym_episode(name, init[e].numpy(), trees[m])
            fused_obs = result.observations[(result.member == m) & (result.episode == e)].numpy()
            # rewards: gymnasium's reward may be a float32 (MountainCarContinuous) or float64
            if length == int(result.lengths[m, e]) and np.isclose(ret, float(result.returns[m, e]),
                                                                  rtol=1e-6, atol=1e-6):
                same += 1
                if name not in LAST_BIT:
                    np.testing.assert_array_equal(fused_obs, obs)
            else:
                assert name in LAST_BIT, (m, e, ret, length, result.returns[m, e], result.lengths[m, e])
            k = min(20, length, len(fused_obs))  # the first steps agree to float32 resolution anyway
            np.testing.assert_allclose(fused_obs[:k], obs[:k], rtol=0, atol=1e-5)
    assert same >= (0.75 if name in LAST_BIT else 1.0) * trees.ensemble_shape[0] * episodes


def _libm(fn):
    """``fn`` (``math.sin``/``math.cos``: the C library's, as the kernel calls) on a tensor."""
    return lambda t: torch.tensor([fn(v) for v in t.reshape(-1).tolist()], dtype=t.dtype).reshape(t.shape)


@pytest.mark.cpu_sensitive
@pytest.mark.parametrize("name", ENV_NAMES)
def test_one_step_equals_the_torch_envs_dynamics_bit_for_bit_with_the_same_sin_and_cos(name, monkeypatch):
    env = make_env(name, batch_size=1000, backend="torch", seed=3)
    g = torch.Generator().manual_seed(1)
    states = env.sample_initial_state(1000)
    states = states + 3 * torch.randn(states.shape, generator=g, dtype=torch.float64)  # off the reset law
    if ENVS[name].discrete:
        actions = torch.randint(0, ENVS[name].n_actions, (1000,), generator=g)
    else:
        actions = (6 * torch.rand(1000, 1, generator=g) - 3).float()  # in and out of the bounds
    for fresh in (True, False):
        flags = torch.full((1000,), fresh)
        state, reward, term, obs = _fused.step(name, states, actions, flags)
        # torch's vectorised sin/cos may differ from libm's in the last bit: the kernel is then
        # within an ulp of the torch env ...
        ref_state, ref_reward, ref_term = env._dynamics(states, actions, flags)
        torch.testing.assert_close(state, ref_state, rtol=1e-14, atol=1e-14)
        torch.testing.assert_close(reward, ref_reward, rtol=1e-14, atol=1e-14)
        # ... and with libm's sin and cos in the torch env, every other operation must agree exactly
        with monkeypatch.context() as m:
            m.setattr(torch, "sin", _libm(math.sin))
            m.setattr(torch, "cos", _libm(math.cos))
            ref_state, ref_reward, ref_term = env._dynamics(states, actions, flags)
            ref_obs = env._observe(ref_state)
        assert torch.equal(state, ref_state) and torch.equal(reward, ref_reward)
        assert torch.equal(term, ref_term) and torch.equal(obs, ref_obs)


def test_the_kernel_refuses_arrays_that_do_not_fit_the_env():
    arrays = _fused.fused_policy(TreePolicy(ensemble("cartpole"), make_env("cartpole")), "cartpole")
    init = make_env("cartpole", backend="torch", seed=0).sample_initial_state(5).repeat(6, 1)
    with pytest.raises(ValueError, match="expected init"):  # acrobot observes 6 features, not 4
        _fused.run("acrobot", init, 5, arrays, 500, record_observations=True)
    with pytest.raises(ValueError, match="expected init"):  # 7 episodes per tree, states for 5
        _fused.run("cartpole", init, 7, arrays, 500, record_observations=True)
    with pytest.raises(ValueError, match="expected states"):
        _fused.step("cartpole", torch.zeros(3, 2), torch.zeros(3, dtype=torch.int64))


def test_the_load_refuses_a_kernel_that_does_not_implement_the_torch_envs_declarations(monkeypatch):
    from torchrl_trees.envs import CartPoleTorchEnv

    assert _fused.ENV_IDS == {name: cls.native_id for name, cls in TORCH_ENVS.items()}  # all six, declared
    monkeypatch.setattr(CartPoleTorchEnv, "state_dim", 5)
    cartpole = "cartpole (native_id 1): state_dim is 5 in Python, 4 in the kernel"
    with pytest.raises(KernelMismatch, match=re.escape(cartpole)):
        build(_fused.SOURCE)
    # an error, not the torch fallback: load() and evaluate under "auto" raise it too
    monkeypatch.setattr(_fused, "_loaded", functools.cache(_fused._loaded.__wrapped__))
    with pytest.raises(KernelMismatch, match=re.escape(cartpole)):
        evaluate(TreePolicy(controller("mountaincar"), make_env("mountaincar")), "mountaincar", episodes=2, seed=0)
    monkeypatch.setattr(CartPoleTorchEnv, "state_dim", 4)
    build(_fused.SOURCE)  # as declared again
    # two envs with the same dims swapped: the names and action types tell them apart
    monkeypatch.setitem(_fused.ENV_IDS, "mountaincar", 4)
    with pytest.raises(KernelMismatch) as err:
        build(_fused.SOURCE)
    assert str(err.value).startswith(
        "the rollout kernel (rollout.c) does not match the torch envs: no torch env declares the kernel's env 3 "
        "(mountaincar); mountaincar (native_id 4): name is 'mountaincar' in Python, 'mountaincar_continuous' in "
        "the kernel; mountaincar (native_id 4): continuous is False in Python, True in the kernel (Python declares")
    monkeypatch.setitem(_fused.ENV_IDS, "mountaincar", 9)
    with pytest.raises(KernelMismatch, match=re.escape("mountaincar (native_id 9): the kernel has no env 9 (it has 0 to 5)")):
        build(_fused.SOURCE)


@pytest.mark.parametrize("name", ENV_NAMES)
def test_fused_evaluation_equals_the_torch_backend(name):
    policy = TreePolicy(ensemble(name), make_env(name))
    ref = evaluate(policy, name, episodes=40, seed=11, backend="torch", progress=False)
    got = evaluate(policy, name, episodes=40, seed=11, backend="fused")
    same = (got.lengths == ref.lengths) & torch.isclose(got.returns, ref.returns, rtol=1e-9, atol=1e-9)
    if name in ("mountaincar", "mountaincar_continuous", "cartpole"):
        assert bool(same.all())
        assert torch.equal(got.returns, ref.returns)
        assert torch.equal(got.member, ref.member) and torch.equal(got.episode, ref.episode)
        torch.testing.assert_close(got.observations, ref.observations, rtol=0, atol=1e-6)
    else:
        assert float(same.double().mean()) >= 0.8
        spread = float(ref.returns.std()) + 1e-9
        assert float((got.mean_return - ref.mean_return).abs().max()) <= 0.25 * spread
    assert got.observations.shape[0] == int(got.lengths.sum())


@pytest.mark.cpu_sensitive
def test_threads_and_the_recording_mode_do_not_change_a_bit(monkeypatch):
    name = "cartpole_swingup"
    arrays = _fused.fused_policy(TreePolicy(ensemble(name), make_env(name)), name)
    init = make_env(name, backend="torch", seed=0).sample_initial_state(50).repeat(6, 1)
    runs = [_fused.run(name, init, 50, arrays, 1000, record_observations=True, n_threads=k)
            for k in (1, 2, 3)]
    monkeypatch.setattr(_fused, "PADDED_BYTES", 0)  # record in place after a run for the lengths
    runs.append(_fused.run(name, init, 50, arrays, 1000, record_observations=True, n_threads=2))
    for other in runs[1:]:
        for a, b in zip(runs[0], other, strict=True):
            assert torch.equal(a, b)


def test_auto_uses_the_fused_kernel_for_trees_only_and_falls_back_without_it(monkeypatch):
    name = "mountaincar"
    policy = TreePolicy(controller(name), make_env(name))
    calls = []
    real_run = _fused.run
    monkeypatch.setattr(_fused, "run", lambda *a, **k: calls.append(1) or real_run(*a, **k))
    auto = evaluate(policy, name, episodes=5, seed=0)
    assert calls == [1]
    # an actor that is not a TreePolicy runs on the torch env
    push = TensorDictModule(lambda obs: torch.full(obs.shape[:-1], 2, dtype=torch.int64),
                            in_keys=["observation"], out_keys=["action"])
    evaluate(push, name, episodes=5, seed=0, progress=False)
    assert calls == [1]
    # a float64 tree too (the kernel runs float32 trees)
    tree64 = controller(name)
    tree64 = ObliqueTree(tree64.weight.double(), tree64.threshold.double(), tree64.leaf_value.double())
    assert _fused.fused_policy(TreePolicy(tree64, make_env(name)), name) is None
    # without a compiler, auto gives the torch backend's result and says why, once
    monkeypatch.setattr(_fused, "_loaded", lambda: (None, "no C compiler found"))
    _fused.warn_unavailable.cache_clear()
    with pytest.warns(RuntimeWarning, match=r"batched torch envs.*no C compiler found.*TORCHRL_TREES_CC"):
        fallback = evaluate(policy, name, episodes=5, seed=0, progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        evaluate(policy, name, episodes=5, seed=0, progress=False)
    _fused.warn_unavailable.cache_clear()
    assert calls == [1] and torch.equal(fallback.returns, auto.returns)
    with pytest.raises(RuntimeError, match=r"no C compiler found.*apt-get install gcc"):
        evaluate(policy, name, episodes=5, seed=0, backend="fused")


def test_fused_refuses_what_it_cannot_run_with_the_fix():
    push = TensorDictModule(lambda obs: torch.zeros(obs.shape[:-1], dtype=torch.int64),
                            in_keys=["observation"], out_keys=["action"])
    with pytest.raises(ValueError, match=r"backend='fused' runs a TreePolicy.*TensorDictModule.*backend='auto'"):
        evaluate(push, "cartpole", episodes=2, seed=0, backend="fused")
    policy = TreePolicy(controller("cartpole"), make_env("cartpole"))
    with pytest.raises(ValueError, match="lunarlander"):
        evaluate(TreePolicy(random_tree("lunarlander", 2, 0), make_env("lunarlander", backend="gym")),
                 "lunarlander", episodes=2, seed=0, backend="fused")
    assert evaluate(policy, "cartpole", episodes=3, seed=0).returns.shape == (1, 3)
    # a tree of a 3-action env on CartPole: not run fused, refused by the torch env's action check
    three = TreePolicy(random_tree("mountaincar", 2, 0).with_depth(2), make_env("mountaincar"))
    three_on_cartpole = ObliqueTree(torch.randn(3, 4), torch.zeros(3), torch.eye(3)[[0, 1, 2, 2]])
    assert _fused.fused_policy(TreePolicy(three_on_cartpole, make_env("mountaincar").action_spec),
                               "cartpole") is None
    assert _fused.fused_policy(three, "mountaincar") is not None
    with pytest.raises(ValueError, match="action"):
        evaluate(TreePolicy(three_on_cartpole, make_env("mountaincar").action_spec), "cartpole",
                 episodes=20, seed=0, progress=False)


def _returns_in_child(queue, name, init, arrays):
    returns, lengths, _ = _fused.run(name, init, 50, arrays, 500, record_observations=False, n_threads=2)
    queue.put((returns.tolist(), lengths.tolist()))


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")
def test_a_forked_child_runs_on_threads_of_its_own():
    # the parent's pool exists before the fork; the child's copy of it has no threads
    name = "cartpole"
    arrays = _fused.fused_policy(TreePolicy(ensemble(name), make_env(name)), name)
    init = make_env(name, backend="torch", seed=0).sample_initial_state(50).repeat(6, 1)
    returns, lengths, _ = _fused.run(name, init, 50, arrays, 500, record_observations=False, n_threads=2)
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_returns_in_child, args=(queue, name, init, arrays))
    child.start()
    try:
        got = queue.get(timeout=60)
    finally:
        child.join(10)
        if child.is_alive():
            child.kill()
    assert got == (returns.tolist(), lengths.tolist())


def test_fused_takes_exactly_the_action_encodings_the_torch_env_takes():
    from torchrl.data import Bounded, Categorical, OneHot

    tree = controller("cartpole")
    # float32 indices: the torch env refuses them, and so does auto (it does not run them fused)
    floats = TreePolicy(tree, Categorical(2, dtype=torch.float32))
    assert _fused.fused_policy(floats, "cartpole") is None
    assert "int64 indices" in _fused.why_not(floats, "cartpole")
    with pytest.raises(ValueError, match="integer indices"):
        evaluate(floats, "cartpole", episodes=3, seed=0, progress=False)
    # one-hot actions (TorchRL's default spec is bool) encode the same index
    onehot = TreePolicy(tree, OneHot(2))
    assert _fused.fused_policy(onehot, "cartpole") is not None
    got = evaluate(onehot, "cartpole", episodes=10, seed=0)
    ref = evaluate(onehot, "cartpole", episodes=10, seed=0, backend="torch", progress=False)
    assert torch.equal(got.returns, ref.returns) and torch.equal(got.lengths, ref.lengths)
    # a float64 continuous spec narrower than the env's bounds: the policy's clip, then the env's
    narrow = TreePolicy(controller("pendulum"), Bounded(low=-0.7, high=1.3, shape=(1,), dtype=torch.float64))
    got = evaluate(narrow, "pendulum", episodes=10, seed=0)
    ref = evaluate(narrow, "pendulum", episodes=10, seed=0, backend="torch", progress=False)
    torch.testing.assert_close(got.returns, ref.returns, rtol=1e-9, atol=1e-9)
