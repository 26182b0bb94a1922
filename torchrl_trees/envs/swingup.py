"""CartPole-SwingUp as a gymnasium environment (``CartPoleSwingUp-v1``), the variant of the paper.

The pole starts hanging down and must be swung up and balanced on a cart with friction.

State ``(x, x_dot, theta, theta_dot)`` with ``theta = 0`` upright; observation
``(x, x_dot, cos theta, sin theta, theta_dot)``. Three discrete actions push the cart with a force of
``-10``, ``0`` or ``+10``. Dynamics (``M = m_cart + m_pole``, friction ``b``, half the usual
"4/3" rod inertia form of the swing-up equations), explicit Euler with step ``dt``, position and angle
advanced with the *old* velocities::

    x_acc     = (-2 m_p l θ̇² sin θ + 3 m_p g sin θ cos θ + 4 F - 4 b ẋ) / (4 M - 3 m_p cos² θ)
    theta_acc = (-3 m_p l θ̇² sin θ cos θ + 6 M g sin θ + 6 (F - b ẋ) cos θ) / (4 l M - 3 m_p l cos² θ)

Reward ``(1 + cos θ') / 2`` of the next state (1 upright, 0 hanging); the episode terminates when
``|x| > 2.4`` and is truncated after 1000 steps (by the registration's ``TimeLimit``).
"""

from __future__ import annotations

import math
from typing import ClassVar

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from torchrl_trees.envs.batched import BatchedEnv

__all__ = ["CartPoleSwingUpEnv", "CartPoleSwingUpTorchEnv", "SwingUpParams"]


class SwingUpParams:
    """Physical constants of CartPole-SwingUp (shared by the gymnasium and the torch version)."""

    gravity = 9.82
    mass_cart = 0.5
    mass_pole = 0.5
    pole_length = 0.6
    friction = 0.1
    force_mag = 10.0
    dt = 0.01
    x_threshold = 2.4
    init_mean = (0.0, 0.0, math.pi, 0.0)
    init_std = 0.2
    forces = (-10.0, 0.0, 10.0)


def _euler_step(p: SwingUpParams, x, x_dot, theta, theta_dot, force, lib):
    """The next ``(x, x_dot, theta, theta_dot)``: one explicit Euler step of the swing-up equations,
    position and angle advanced with the old velocities. ``lib``: ``math`` for floats, ``torch``
    for tensors."""
    sin, cos = lib.sin(theta), lib.cos(theta)
    m_p, l_, b = p.mass_pole, p.pole_length, p.friction
    total = p.mass_cart + p.mass_pole
    x_acc = (
        -2 * m_p * l_ * theta_dot**2 * sin + 3 * m_p * p.gravity * sin * cos + 4 * force - 4 * b * x_dot
    ) / (4 * total - 3 * m_p * cos**2)
    theta_acc = (
        -3 * m_p * l_ * theta_dot**2 * sin * cos
        + 6 * total * p.gravity * sin
        + 6 * (force - b * x_dot) * cos
    ) / (4 * l_ * total - 3 * m_p * l_ * cos**2)
    return x + p.dt * x_dot, x_dot + p.dt * x_acc, theta + p.dt * theta_dot, theta_dot + p.dt * theta_acc


class CartPoleSwingUpEnv(gym.Env):
    """Swing a pole up from hanging and balance it (see the module docstring for the equations).

    Example:
        >>> import gymnasium as gym
        >>> import torchrl_trees.envs  # registers CartPoleSwingUp-v1
        >>> env = gym.make("CartPoleSwingUp-v1")
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape
        (5,)
    """

    metadata: ClassVar[dict] = {"render_modes": [], "render_fps": 100}

    def __init__(self, render_mode: str | None = None):
        if render_mode is not None:
            raise ValueError("CartPoleSwingUp-v1 has no rendering; pass render_mode=None")
        self.params = SwingUpParams()
        high = np.array([2 * self.params.x_threshold, np.inf, 1.0, 1.0, np.inf], dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.action_space = spaces.Discrete(3)
        self.state: np.ndarray | None = None

    def _obs(self) -> np.ndarray:
        x, x_dot, theta, theta_dot = self.state
        return np.array([x, x_dot, math.cos(theta), math.sin(theta), theta_dot], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        p = self.params
        self.state = self.np_random.normal(
            loc=np.asarray(p.init_mean), scale=p.init_std, size=(4,)
        ).astype(np.float64)
        return self._obs(), {}

    def step(self, action):
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        p = self.params
        x, x_dot, theta, theta_dot = _euler_step(p, *(float(v) for v in self.state), p.forces[int(action)], math)
        self.state = np.array([x, x_dot, theta, theta_dot], dtype=np.float64)
        reward = (1.0 + math.cos(theta)) / 2.0
        terminated = bool(abs(x) > p.x_threshold)
        return self._obs(), reward, terminated, False, {}


class CartPoleSwingUpTorchEnv(BatchedEnv):
    """Batched pure-torch ``CartPoleSwingUp-v1``: same equations, float64 state, as the gym env above.

    Reset ``N((0, 0, pi, 0), 0.2²)`` per coordinate; terminated when ``|x| > 2.4``; truncated after
    1000 steps.
    """

    name = "cartpole_swingup"
    native_id = 2
    state_dim = 4
    params = SwingUpParams()

    def _sample_state(self, shape):
        p = self.params
        noise = torch.randn((*shape, 4), generator=self.rng, dtype=torch.float64, device=self.device)
        mean = torch.tensor(p.init_mean, dtype=torch.float64, device=self.device)
        return mean + p.init_std * noise

    def _observe(self, state):
        x, x_dot, theta, theta_dot = state.unbind(-1)
        obs = (x, x_dot, torch.cos(theta), torch.sin(theta), theta_dot)
        return torch.stack(obs, -1).to(torch.float32)

    def _dynamics(self, state, action, fresh):
        p = self.params
        force = (action - 1).to(torch.float64) * p.force_mag  # forces = (-10, 0, 10)
        x, x_dot, theta, theta_dot = _euler_step(p, *state.unbind(-1), force, torch)
        reward = (1.0 + torch.cos(theta)) / 2.0
        terminated = torch.abs(x) > p.x_threshold
        return torch.stack((x, x_dot, theta, theta_dot), -1), reward, terminated
