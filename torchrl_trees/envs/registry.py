"""The seven environments of the paper (Table 1) and what the library needs to know about them."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

__all__ = ["ENVS", "EnvSpec", "get_spec"]


@dataclass(frozen=True)
class EnvSpec:
    """Static facts about one environment.

    Attributes:
        name: short name used everywhere in the library and the config tree (``"pendulum"``).
        gym_id: the gymnasium id (``"Pendulum-v1"``); ``None`` for an env that has none (a
            TorchRL env of :func:`~torchrl_trees.envs.resolve_env`).
        reward_threshold: mean return over 100 episodes at which the task counts as solved
            (the paper's Table 1, :math:`R_{solved}`); ``None`` for an env without one (then no
            run on it is reported as solved or not).
        max_episode_steps: step limit after which an episode is truncated.
        observation_names: one readable name per observation dimension.
        observation_low / observation_high: the observation-space bounds (``±inf`` where unbounded).
        angle_pairs: ``(cos_index, sin_index)`` pairs of observation dimensions that encode one angle.
        discrete: ``True`` for a discrete action space (``n_actions`` choices), else continuous.
        action_names: readable names of the discrete actions (or of the action dimensions).
        action_low / action_high: bounds of a continuous action (empty for discrete actions).

    Example:
        >>> from torchrl_trees.envs import ENVS
        >>> ENVS["pendulum"].observation_names
        ('cos_theta', 'sin_theta', 'theta_dot')
        >>> ENVS["pendulum"].angle_pairs
        ((0, 1),)
    """

    name: str
    gym_id: str | None
    reward_threshold: float | None
    max_episode_steps: int
    observation_names: tuple[str, ...]
    observation_low: tuple[float, ...]
    observation_high: tuple[float, ...]
    discrete: bool
    action_names: tuple[str, ...]
    angle_pairs: tuple[tuple[int, int], ...] = ()
    action_low: tuple[float, ...] = field(default=())
    action_high: tuple[float, ...] = field(default=())

    def __post_init__(self) -> None:
        d = len(self.observation_names)
        if not (len(self.observation_low) == len(self.observation_high) == d):
            raise ValueError(f"{self.name}: observation bounds must have {d} entries")
        for c, s in self.angle_pairs:
            if not (0 <= c < d and 0 <= s < d):
                raise ValueError(f"{self.name}: angle pair {(c, s)} out of range")
        if not isinstance(self.max_episode_steps, int) or self.max_episode_steps < 1:
            raise ValueError(f"{self.name}: max_episode_steps must be an int >= 1, got {self.max_episode_steps!r}")
        if not self.discrete and not (len(self.action_low) == len(self.action_high) == len(self.action_names)):
            raise ValueError(f"{self.name}: continuous actions need one bound per action name")

    @property
    def registered(self) -> bool:
        """Whether this is an entry of :data:`ENVS` (the fast path), up to its reward threshold and its
        feature and action names (:func:`~torchrl_trees.envs.resolve_env` may set all three)."""
        entry = ENVS.get(self.name)
        return entry is not None and replace(
            entry, reward_threshold=self.reward_threshold, observation_names=self.observation_names,
            action_names=self.action_names) == self

    @property
    def observation_dim(self) -> int:
        """Number of observation dimensions ``D``."""
        return len(self.observation_names)

    @property
    def n_actions(self) -> int:
        """Number of discrete actions (classification targets); 0 for continuous envs."""
        return len(self.action_names) if self.discrete else 0

    @property
    def action_dim(self) -> int:
        """Dimension of a continuous action; 1 for discrete envs (the action index)."""
        return 1 if self.discrete else len(self.action_low)


_INF = math.inf
_PI = math.pi

ENVS: dict[str, EnvSpec] = {
    spec.name: spec
    for spec in (
        EnvSpec(
            name="acrobot",
            gym_id="Acrobot-v1",
            reward_threshold=-100.0,
            max_episode_steps=500,
            observation_names=(
                "cos_theta1", "sin_theta1", "cos_theta2", "sin_theta2", "theta1_dot", "theta2_dot",
            ),
            observation_low=(-1.0, -1.0, -1.0, -1.0, -4 * _PI, -9 * _PI),
            observation_high=(1.0, 1.0, 1.0, 1.0, 4 * _PI, 9 * _PI),
            angle_pairs=((0, 1), (2, 3)),
            discrete=True,
            action_names=("torque -1", "torque 0", "torque +1"),
        ),
        EnvSpec(
            name="cartpole",
            gym_id="CartPole-v1",
            reward_threshold=475.0,
            max_episode_steps=500,
            observation_names=("x", "x_dot", "theta", "theta_dot"),
            observation_low=(-4.8, -_INF, -0.41887903, -_INF),
            observation_high=(4.8, _INF, 0.41887903, _INF),
            discrete=True,
            action_names=("push left", "push right"),
        ),
        EnvSpec(
            name="cartpole_swingup",
            gym_id="CartPoleSwingUp-v1",
            reward_threshold=840.0,
            max_episode_steps=1000,
            observation_names=("x", "x_dot", "cos_theta", "sin_theta", "theta_dot"),
            observation_low=(-4.8, -_INF, -1.0, -1.0, -_INF),
            observation_high=(4.8, _INF, 1.0, 1.0, _INF),
            angle_pairs=((2, 3),),
            discrete=True,
            action_names=("push left", "no push", "push right"),
        ),
        EnvSpec(
            name="lunarlander",
            gym_id="LunarLander-v3",
            reward_threshold=200.0,
            max_episode_steps=1000,
            observation_names=("x", "y", "vx", "vy", "angle", "angular_velocity", "left_leg", "right_leg"),
            observation_low=(-2.5, -2.5, -10.0, -10.0, -2 * _PI, -10.0, 0.0, 0.0),
            observation_high=(2.5, 2.5, 10.0, 10.0, 2 * _PI, 10.0, 1.0, 1.0),
            discrete=True,
            action_names=("noop", "fire left engine", "fire main engine", "fire right engine"),
        ),
        EnvSpec(
            name="mountaincar",
            gym_id="MountainCar-v0",
            reward_threshold=-110.0,
            max_episode_steps=200,
            observation_names=("position", "velocity"),
            observation_low=(-1.2, -0.07),
            observation_high=(0.6, 0.07),
            discrete=True,
            action_names=("accelerate left", "no acceleration", "accelerate right"),
        ),
        EnvSpec(
            name="mountaincar_continuous",
            gym_id="MountainCarContinuous-v0",
            reward_threshold=90.0,
            max_episode_steps=999,
            observation_names=("position", "velocity"),
            observation_low=(-1.2, -0.07),
            observation_high=(0.6, 0.07),
            discrete=False,
            action_names=("force",),
            action_low=(-1.0,),
            action_high=(1.0,),
        ),
        EnvSpec(
            name="pendulum",
            gym_id="Pendulum-v1",
            reward_threshold=-170.0,
            max_episode_steps=200,
            observation_names=("cos_theta", "sin_theta", "theta_dot"),
            observation_low=(-1.0, -1.0, -8.0),
            observation_high=(1.0, 1.0, 8.0),
            angle_pairs=((0, 1),),
            discrete=False,
            action_names=("torque",),
            action_low=(-2.0,),
            action_high=(2.0,),
        ),
    )
}


def get_spec(name: str) -> EnvSpec:
    """Return the :class:`EnvSpec` of ``name``; an unknown name lists the valid ones.

    >>> get_spec("cartpole").gym_id
    'CartPole-v1'
    """
    if isinstance(name, EnvSpec):
        return name
    try:
        return ENVS[name]
    except KeyError:
        raise KeyError(
            f"unknown environment {name!r}; valid names are: {', '.join(sorted(ENVS))}"
        ) from None
