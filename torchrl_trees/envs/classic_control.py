"""Pure-torch, batched versions of gymnasium's classic-control tasks (gymnasium 1.4 source).

Every class mirrors the ``step``/``reset`` of its gymnasium counterpart line by line, in the same
floating-point precision and the same order of operations, and adds gymnasium's ``TimeLimit``
(``truncated`` at the registry's step limit). Precision choices, from gymnasium's source:

- ``CartPole-v1``, ``MountainCar-v0``: ``float64`` state and arithmetic throughout.
- ``Pendulum-v1``: ``float64`` state; the ``float32`` torque enters as numpy computes it
  (``3.0 * u`` and ``0.001 * u**2`` rounded to ``float32``).
- ``MountainCarContinuous-v0``: the reset state is ``float64``, every later state ``float32``; the
  velocity update mixes ``float32`` and ``float64`` exactly as numpy's promotion rules do.
- ``Acrobot-v1``: the reset state is rounded to ``float32``, then RK4 ("book" dynamics) in ``float64``.

Example:
    >>> import torch
    >>> from torchrl_trees.envs import make_env
    >>> env = make_env("pendulum", batch_size=8, backend="torch", seed=0)
    >>> td = env.rollout(200, break_when_any_done=False)
    >>> td["next", "truncated"][:, -1].all().item()  # the 200-step time limit
    True
"""

from __future__ import annotations

import math

import torch

from torchrl_trees.envs.batched import BatchedEnv, f32


def _f32(value: float) -> float:
    """The float32 nearest to ``value``, as a Python float (what numpy makes of a weak scalar)."""
    return float(torch.tensor(value, dtype=torch.float32))

__all__ = [
    "AcrobotTorchEnv",
    "CartPoleTorchEnv",
    "MountainCarContinuousTorchEnv",
    "MountainCarTorchEnv",
    "PendulumTorchEnv",
]


class CartPoleTorchEnv(BatchedEnv):
    """``CartPole-v1``: state ``(x, x_dot, theta, theta_dot)``, obs = state, 2 actions, reward 1.

    Reset uniform in ``[-0.05, 0.05]^4``; Euler integration with ``tau = 0.02``; terminated when
    ``|x| > 2.4`` or ``|theta| > 12°``; truncated after 500 steps.
    """

    name = "cartpole"
    native_id = 1
    state_dim = 4
    gravity = 9.8
    masscart = 1.0
    masspole = 0.1
    total_mass = masspole + masscart
    length = 0.5
    polemass_length = masspole * length
    force_mag = 10.0
    tau = 0.02
    theta_threshold_radians = 12 * 2 * math.pi / 360
    x_threshold = 2.4

    def _sample_state(self, shape):
        return self._uniform((*shape, 4), -0.05, 0.05)

    def _dynamics(self, state, action, fresh):
        x, x_dot, theta, theta_dot = state.unbind(-1)
        force = torch.where(action == 1, self.force_mag, -self.force_mag).to(state.dtype)
        costheta, sintheta = torch.cos(theta), torch.sin(theta)
        temp = (force + self.polemass_length * torch.square(theta_dot) * sintheta) / self.total_mass
        thetaacc = (self.gravity * sintheta - costheta * temp) / (
            self.length * (4.0 / 3.0 - self.masspole * torch.square(costheta) / self.total_mass)
        )
        xacc = temp - self.polemass_length * thetaacc * costheta / self.total_mass
        x = x + self.tau * x_dot
        x_dot = x_dot + self.tau * xacc
        theta = theta + self.tau * theta_dot
        theta_dot = theta_dot + self.tau * thetaacc
        terminated = (x.abs() > self.x_threshold) | (theta.abs() > self.theta_threshold_radians)
        return torch.stack((x, x_dot, theta, theta_dot), -1), torch.ones_like(x), terminated


def _angle_normalize(x: torch.Tensor) -> torch.Tensor:
    return torch.remainder(x + math.pi, 2 * math.pi) - math.pi


class PendulumTorchEnv(BatchedEnv):
    """``Pendulum-v1``: state ``(theta, theta_dot)``, obs ``(cos, sin, theta_dot)``, torque in ``[-2, 2]``.

    Reset uniform in ``[-pi, pi] x [-1, 1]``; reward ``-(angle² + 0.1 theta_dot² + 0.001 u²)``;
    never terminates; truncated after 200 steps.
    """

    name = "pendulum"
    native_id = 5
    state_dim = 2
    max_speed = 8
    max_torque = 2.0
    dt = 0.05
    g = 10.0
    m = 1.0
    l = 1.0  # noqa: E741 (gymnasium's name)

    def _sample_state(self, shape):
        th = self._uniform(shape, -math.pi, math.pi)
        thdot = self._uniform(shape, -1.0, 1.0)
        return torch.stack((th, thdot), -1)

    def _observe(self, state):
        th, thdot = state.unbind(-1)
        return torch.stack((torch.cos(th), torch.sin(th), thdot), -1).to(torch.float32)

    def _dynamics(self, state, action, fresh):
        th, thdot = state.unbind(-1)
        g, m, l, dt = self.g, self.m, self.l, self.dt  # noqa: E741
        u32 = action[..., 0].clamp(-self.max_torque, self.max_torque)
        u = u32.to(torch.float64)
        # numpy: 0.001 * (u**2) and 3.0 * u are float32 products (u is np.float32)
        u_cost = f32(_f32(0.001) * f32(u * u))
        costs = _angle_normalize(th) ** 2 + 0.1 * thdot**2 + u_cost
        newthdot = thdot + (3 * g / (2 * l) * torch.sin(th) + f32(3.0 / (m * l**2) * u)) * dt
        newthdot = newthdot.clamp(-self.max_speed, self.max_speed)
        newth = th + newthdot * dt
        terminated = torch.zeros_like(fresh)
        return torch.stack((newth, newthdot), -1), -costs, terminated


class _MountainCarTrack(BatchedEnv):
    """What both MountainCar tasks share: the track and the reset law."""

    state_dim = 2
    min_position = -1.2
    max_position = 0.6
    max_speed = 0.07
    goal_velocity = 0

    def _sample_state(self, shape):
        pos = self._uniform(shape, -0.6, -0.4)
        return torch.stack((pos, torch.zeros_like(pos)), -1)


class MountainCarTorchEnv(_MountainCarTrack):
    """``MountainCar-v0``: state = obs ``(position, velocity)``, 3 actions, reward -1 per step.

    Reset position uniform in ``[-0.6, -0.4]``, velocity 0; terminated at ``position >= 0.5``;
    truncated after 200 steps.
    """

    name = "mountaincar"
    native_id = 3
    goal_position = 0.5
    force = 0.001
    gravity = 0.0025

    def _dynamics(self, state, action, fresh):
        position, velocity = state.unbind(-1)
        velocity = velocity + (
            (action - 1).to(torch.float64) * self.force + torch.cos(3 * position) * (-self.gravity)
        )
        velocity = velocity.clamp(-self.max_speed, self.max_speed)
        position = (position + velocity).clamp(self.min_position, self.max_position)
        velocity = torch.where((position == self.min_position) & (velocity < 0), 0.0, velocity)
        terminated = (position >= self.goal_position) & (velocity >= self.goal_velocity)
        return torch.stack((position, velocity), -1), torch.full_like(position, -1.0), terminated


class MountainCarContinuousTorchEnv(_MountainCarTrack):
    """``MountainCarContinuous-v0``: obs ``(position, velocity)``, force in ``[-1, 1]``.

    Reward ``100`` on reaching ``position >= 0.45`` minus ``0.1 a²`` per step; truncated after 999
    steps. The ``float32``/``float64`` mix of gymnasium's arithmetic is reproduced (see :meth:`_update`).
    """

    name = "mountaincar_continuous"
    native_id = 4
    min_action = -1.0
    max_action = 1.0
    goal_position = 0.45
    power = 0.0015

    def _dynamics(self, state, action, fresh):
        a = action[..., 0].to(torch.float64)
        if not bool(fresh.any()):
            return self._update(state, a, float32_state=True)
        if bool(fresh.all()):
            return self._update(state, a, float32_state=False)
        new32, r32, t32 = self._update(state, a, float32_state=True)
        new64, r64, t64 = self._update(state, a, float32_state=False)
        return (
            torch.where(fresh.unsqueeze(-1), new64, new32),
            torch.where(fresh, r64, r32),
            torch.where(fresh, t64, t32),
        )

    def _update(self, state, a, *, float32_state: bool):
        """gymnasium's step on a float64 reset state, or (``float32_state``) on a float32 state.

        numpy's promotion: a Python float meeting an ``np.float32`` becomes float32 (so constants
        compare and add as float32 on a float32 state); ``force`` is a Python float when clipped,
        an ``np.float32`` otherwise.
        """
        r = f32 if float32_state else (lambda x: x)
        c = _f32 if float32_state else (lambda x: x)
        position, velocity = state.unbind(-1)
        clipped = (a < self.min_action) | (a > self.max_action)
        force = a.clamp(self.min_action, self.max_action)
        cos_term = 0.0025 * torch.cos(r(3 * position))
        inc = torch.where(
            clipped, force * self.power - cos_term, f32(f32(force * _f32(self.power)) - f32(cos_term))
        )
        velocity = r(velocity + r(inc))
        velocity = velocity.clamp(-c(self.max_speed), c(self.max_speed))
        position = r(position + velocity).clamp(c(self.min_position), c(self.max_position))
        velocity = torch.where((position == c(self.min_position)) & (velocity < 0), 0.0, velocity)
        terminated = (position >= c(self.goal_position)) & (velocity >= self.goal_velocity)
        reward = torch.where(terminated, 100.0, 0.0) - a * a * 0.1
        return torch.stack((f32(position), f32(velocity)), -1), reward, terminated


class AcrobotTorchEnv(BatchedEnv):
    """``Acrobot-v1``: two links, torque ``-1, 0, +1`` on the joint, RK4 over ``dt = 0.2``.

    State ``(theta1, theta2, dtheta1, dtheta2)``, obs ``(cos θ1, sin θ1, cos θ2, sin θ2, dθ1, dθ2)``;
    reset uniform in ``[-0.1, 0.1]^4`` (rounded to float32, as gymnasium); "book" dynamics; reward -1
    per step, 0 on the terminating step (tip above the bar); truncated after 500 steps.
    """

    name = "acrobot"
    native_id = 0
    state_dim = 4
    dt = 0.2
    LINK_LENGTH_1 = 1.0
    LINK_MASS_1 = 1.0
    LINK_MASS_2 = 1.0
    LINK_COM_POS_1 = 0.5
    LINK_COM_POS_2 = 0.5
    LINK_MOI = 1.0
    MAX_VEL_1 = 4 * math.pi
    MAX_VEL_2 = 9 * math.pi

    def _sample_state(self, shape):
        return f32(self._uniform((*shape, 4), -0.1, 0.1))

    def _observe(self, s):
        th1, th2, d1, d2 = s.unbind(-1)
        obs = (torch.cos(th1), torch.sin(th1), torch.cos(th2), torch.sin(th2), d1, d2)
        return torch.stack(obs, -1).to(torch.float32)

    def _dsdt(self, s, a):
        """Time derivative of the stacked state ``s [4, n]`` under torque ``a [n]``: ``[4, n]``.

        gymnasium's expressions term by term (``sin``/``cos`` of ``theta2`` computed once).
        """
        m1, m2 = self.LINK_MASS_1, self.LINK_MASS_2
        l1 = self.LINK_LENGTH_1
        lc1, lc2 = self.LINK_COM_POS_1, self.LINK_COM_POS_2
        I1 = I2 = self.LINK_MOI
        g = 9.8
        pi = math.pi
        theta1, theta2, dtheta1, dtheta2 = s.unbind(0)
        cos2, sin2 = torch.cos(theta2), torch.sin(theta2)
        d1 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * cos2) + I1 + I2
        d2 = m2 * (lc2**2 + l1 * lc2 * cos2) + I2
        phi2 = m2 * lc2 * g * torch.cos(theta1 + theta2 - pi / 2.0)
        phi1 = (
            -m2 * l1 * lc2 * dtheta2**2 * sin2
            - 2 * m2 * l1 * lc2 * dtheta2 * dtheta1 * sin2
            + (m1 * lc1 + m2 * l1) * g * torch.cos(theta1 - pi / 2)
            + phi2
        )
        ddtheta2 = (a + d2 / d1 * phi1 - m2 * l1 * lc2 * dtheta1**2 * sin2 - phi2) / (
            m2 * lc2**2 + I2 - d2**2 / d1
        )
        ddtheta1 = -(d2 * ddtheta2 + phi1) / d1
        return torch.stack((dtheta1, dtheta2, ddtheta1, ddtheta2))

    def _dynamics(self, state, action, fresh):
        torque = (action - 1).to(torch.float64)  # AVAIL_TORQUE = [-1.0, 0.0, +1]
        y0 = state.movedim(-1, 0)  # [4, *n]: one op per RK4 update instead of four
        dt = self.dt - 0
        dt2 = dt / 2.0
        k1 = self._dsdt(y0, torque)
        k2 = self._dsdt(y0 + dt2 * k1, torque)
        k3 = self._dsdt(y0 + dt2 * k2, torque)
        k4 = self._dsdt(y0 + dt * k3, torque)
        ns = y0 + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        # wrap(x, -pi, pi) of both angles: subtract / add 2 pi until inside
        angles, diff = ns[:2], math.pi - (-math.pi)
        while bool((angles > math.pi).any()):
            angles = torch.where(angles > math.pi, angles - diff, angles)
        while bool((angles < -math.pi).any()):
            angles = torch.where(angles < -math.pi, angles + diff, angles)
        dtheta1 = ns[2].clamp(-self.MAX_VEL_1, self.MAX_VEL_1)  # bound()
        dtheta2 = ns[3].clamp(-self.MAX_VEL_2, self.MAX_VEL_2)
        s = torch.stack((angles[0], angles[1], dtheta1, dtheta2), -1)
        theta1, theta2 = angles.unbind(0)
        terminated = -torch.cos(theta1) - torch.cos(theta2 + theta1) > 1.0
        reward = torch.where(terminated, 0.0, -1.0).to(torch.float64)
        return s, reward, terminated
