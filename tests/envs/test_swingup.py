import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import torchrl_trees.envs  # noqa: F401  (registers CartPoleSwingUp-v1)


def reference_step(state, force):
    """The swing-up equations (Barto et al.'s cart-pole with a free pole), written out independently (no shared code)."""
    g, mc, mp, ln, b, dt = 9.82, 0.5, 0.5, 0.6, 0.1, 0.01
    M = mc + mp
    x, xd, th, thd = state
    s, c = math.sin(th), math.cos(th)
    xacc = (-2 * mp * ln * thd * thd * s + 3 * mp * g * s * c + 4 * force - 4 * b * xd) / (
        4 * M - 3 * mp * c * c
    )
    thacc = (-3 * mp * ln * thd * thd * s * c + 6 * M * g * s + 6 * (force - b * xd) * c) / (
        4 * ln * M - 3 * mp * ln * c * c
    )
    new = (x + dt * xd, xd + dt * xacc, th + dt * thd, thd + dt * thacc)
    return new, (1 + math.cos(new[2])) / 2, abs(new[0]) > 2.4


def test_trajectory_matches_equations():
    env = gym.make("CartPoleSwingUp-v1").unwrapped
    env.reset(seed=0)
    state = (0.1, -0.2, 3.0, 0.5)
    env.state = np.array(state)
    rng = np.random.default_rng(1)
    for _ in range(300):
        a = int(rng.integers(3))
        state, r_ref, term_ref = reference_step(state, (-10.0, 0.0, 10.0)[a])
        obs, r, term, trunc, _ = env.step(a)
        expected = [state[0], state[1], math.cos(state[2]), math.sin(state[2]), state[3]]
        np.testing.assert_allclose(obs, np.float32(expected), rtol=1e-6, atol=1e-6)
        assert r == pytest.approx(r_ref, abs=1e-12)
        assert term == term_ref and not trunc
        if term:
            break


def test_reset_distribution():
    env = gym.make("CartPoleSwingUp-v1").unwrapped
    states = []
    for seed in range(2000):
        env.reset(seed=seed)
        states.append(env.state.copy())
    states = np.array(states)
    np.testing.assert_allclose(states.mean(0), [0, 0, math.pi, 0], atol=0.03)
    np.testing.assert_allclose(states.std(0), [0.2] * 4, atol=0.015)


def test_terminates_off_track_and_truncates_at_1000():
    env = gym.make("CartPoleSwingUp-v1")
    env.reset(seed=0)
    steps = 0
    while True:
        steps += 1
        _, _, term, trunc, _ = env.step(2)  # always push right: leaves the track
        if term or trunc:
            break
    assert term and steps < 1000
    env.reset(seed=0)
    env.unwrapped.params.x_threshold = math.inf  # never leaves the track now
    for steps in range(1, 1001):  # noqa: B007 (steps is read after the loop)
        _, _, term, trunc, _ = env.step(1)
        if term or trunc:
            break
    assert trunc and not term and steps == 1000


def test_gymnasium_check_env():
    check_env(gym.make("CartPoleSwingUp-v1").unwrapped, skip_render_check=True)


def test_hanging_pole_earns_zero_upright_earns_one():
    env = gym.make("CartPoleSwingUp-v1").unwrapped
    env.reset(seed=0)
    env.state = np.array([0.0, 0.0, math.pi, 0.0])
    assert env.step(1)[1] == pytest.approx(0.0, abs=1e-12)
    env.state = np.array([0.0, 0.0, 0.0, 0.0])
    assert env.step(1)[1] == pytest.approx(1.0)
