"""The environments the library knows by name: the paper's seven (Table 1, :data:`PAPER_ENVS`) and eight
continuous-control tasks beyond them (:data:`CONTROL_ENVS`: MuJoCo and Box2D), with what the library
needs to know about them."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

__all__ = ["CONTROL_ENVS", "ENVS", "PAPER_ENVS", "EnvSpec", "get_spec"]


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
        forward_velocity: ``(index, dt)`` for a locomotion task: observation ``index`` is the body's
            forward velocity and ``dt`` the time per step, so ``dt * sum(obs[index])`` over an episode
            estimates the distance it travelled (within ~10 % of MuJoCo's ``x_position``:
            the velocity is sampled once per step); ``None`` for other tasks.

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
    forward_velocity: tuple[int, float] | None = None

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
        if self.forward_velocity is not None and not (0 <= self.forward_velocity[0] < d and self.forward_velocity[1] > 0):
            raise ValueError(f"{self.name}: forward_velocity {self.forward_velocity} must be (index < {d}, dt > 0)")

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

#: The paper's seven environments (its Table 1).
PAPER_ENVS: dict[str, EnvSpec] = {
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


def _planar_walker(*joints: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """A MuJoCo planar walker's observation (torso height and angle, joint angles, then their velocities
    with the torso's x velocity first) and its actions (one torque per joint)."""
    return (("z", "torso_angle", *joints, "x_dot", "z_dot", "torso_angle_dot", *(f"{j}_dot" for j in joints)),
            tuple(f"{j} torque" for j in joints))


def _control(name: str, gym_id: str, threshold: float, names: tuple[tuple[str, ...], tuple[str, ...]],
             *, max_steps: int = 1000, bound: float = 1.0, low=None, high=None, dt: float | None = None,
             forward: str = "x_dot") -> EnvSpec:
    """A continuous-control entry: unbounded observations unless ``low``/``high`` are given, actions in
    ``[-bound, bound]``; ``dt`` (seconds per step) makes it a locomotion task moving along ``forward``."""
    features, actions = names
    d = len(features)
    return EnvSpec(name=name, gym_id=gym_id, reward_threshold=threshold, max_episode_steps=max_steps,
                   observation_names=features, observation_low=tuple(low or (-_INF,) * d),
                   observation_high=tuple(high or (_INF,) * d), discrete=False, action_names=actions,
                   action_low=(-bound,) * len(actions), action_high=(bound,) * len(actions),
                   forward_velocity=None if dt is None else (features.index(forward), dt))


_BIPEDAL_HIGH = (_PI, 5.0, 5.0, 5.0, *(_PI, 5.0, _PI, 5.0, 5.0) * 2, *(1.0,) * 10)
_BIPEDAL_LOW = tuple(-h if i not in (8, 13) else 0.0 for i, h in enumerate(_BIPEDAL_HIGH))

#: Beyond the paper: gymnasium's MuJoCo v5 tasks (the observation and action tables of gymnasium's
#: docs, default constructor arguments) and the two continuous Box2D tasks. The thresholds are
#: gymnasium's ``reward_threshold``; Walker2d has none and gets 3000 (the interpretable-RL zoo's 2000
#: is lower).
CONTROL_ENVS: dict[str, EnvSpec] = {
    spec.name: spec
    for spec in (
        _control("inverted_pendulum", "InvertedPendulum-v5", 950.0,
                 (("x", "pole_angle", "x_dot", "pole_angle_dot"), ("force",)), bound=3.0),
        _control("inverted_double_pendulum", "InvertedDoublePendulum-v5", 9100.0,
                 (("x", "sin_hinge1", "sin_hinge2", "cos_hinge1", "cos_hinge2", "x_dot", "hinge1_dot",
                   "hinge2_dot", "constraint_force_x"), ("force",))),
        _control("swimmer", "Swimmer-v5", 360.0,
                 (("tip_angle", "rotor1_angle", "rotor2_angle", "tip_x_dot", "tip_y_dot", "tip_angle_dot",
                   "rotor1_angle_dot", "rotor2_angle_dot"), ("rotor1 torque", "rotor2 torque")),
                 dt=0.04, forward="tip_x_dot"),
        _control("hopper", "Hopper-v5", 3800.0, _planar_walker("thigh", "leg", "foot"), dt=0.008),
        _control("half_cheetah", "HalfCheetah-v5", 4800.0,
                 _planar_walker("bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot"), dt=0.05),
        _control("walker2d", "Walker2d-v5", 3000.0,
                 _planar_walker("thigh", "leg", "foot", "thigh_left", "leg_left", "foot_left"), dt=0.008),
        _control("lunarlander_continuous", "LunarLanderContinuous-v3", 200.0,
                 (PAPER_ENVS["lunarlander"].observation_names, ("main engine", "lateral boosters")),
                 low=PAPER_ENVS["lunarlander"].observation_low, high=PAPER_ENVS["lunarlander"].observation_high),
        _control("bipedal_walker", "BipedalWalker-v3", 300.0,
                 (("hull_angle", "hull_angle_dot", "x_dot", "y_dot",
                   *(f"{part}{leg}_{what}" for leg in (1, 2) for part, what in (
                       ("hip", "angle"), ("hip", "speed"), ("knee", "angle"), ("knee", "speed"),
                       ("leg", "contact"))),
                   *(f"lidar_{i}" for i in range(10))),
                  ("hip1 torque", "knee1 torque", "hip2 torque", "knee2 torque")),
                 max_steps=1600, low=_BIPEDAL_LOW, high=_BIPEDAL_HIGH),
    )
}

#: Every named env: :data:`PAPER_ENVS` then :data:`CONTROL_ENVS`.
ENVS: dict[str, EnvSpec] = {**PAPER_ENVS, **CONTROL_ENVS}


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
