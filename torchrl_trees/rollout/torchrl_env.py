"""``TorchRLRunner``: ``T × E`` copies of a user's TorchRL env (``backend="auto"`` only).

A ``GymEnv`` / ``GymWrapper`` of a gymnasium env, bare or under ``TransformedEnv`` stacks of
transforms that act row by row (:data:`ROW_WISE_TRANSFORMS`), runs as one batch: the ``T × E``
gymnasium envs are stepped in a loop (only the unfinished ones) under a batched stand-in for the
``GymWrapper``, and the user's transforms (cloned) run once per step on the whole batch. The episodes
are those of stepping the copies one by one: env ``i`` is reset as TorchRL's ``set_seed(s)`` followed by
``reset()`` resets a gymnasium env (``reset(seed=s)``, then ``reset()``), actions, observations,
rewards and done flags are converted as ``GymWrapper`` converts them, so returns, lengths and
observations are the same floats (``tests/test_torchrl_batched.py``). Any other env (another base
env, another transform, ``frame_skip``, an info-dict reader, ...) is stepped copy by copy, as slow
as that env (:func:`why_not_batched` says why).

Episode ``e`` of a ``GymEnv`` is thus gymnasium's *second* episode after ``reset(seed=s[e])``, not
the first one that ``backend="gym"`` runs for the same gymnasium id, nor the registry name's (the
torch env's generator): the same step limit and distribution of returns, other episodes, so one
seed gives another mean return on ``TransformedEnv(GymEnv("Pendulum-v1"), StepCounter())`` than on
``"pendulum"`` (within the spread of the mean; a distilled tree differs as well, since its training
episodes differ). Rewards are ``GymWrapper``'s ``float32``, summed in ``float64``.
"""

from __future__ import annotations

import copy
import functools
import logging

import numpy as np
import torch

from torchrl_trees.envs.actions import check_action
from torchrl_trees.rollout.loop import SteppedRunner
from torchrl_trees.rollout.runner import episode_seeds

logger = logging.getLogger(__name__)

#: TorchRL transforms (exact classes) whose output for a row depends on that row alone (their state,
#: if any, lives in the tensordict), so that a batch of rows gives each row's unbatched result
ROW_WISE_TRANSFORMS = (
    "BinarizeReward", "CatTensors", "ClipTransform", "Compose", "DoubleToFloat", "DTypeCastTransform",
    "ExcludeTransform", "InitTracker", "ObservationNorm", "RenameTransform", "RewardClipping",
    "RewardScaling", "RewardSum", "SelectTransform", "SignTransform", "StepCounter",
)


class TorchRLRunner(SteppedRunner):
    """``n = T × E`` copies (``make_one``) of an unbatched TorchRL ``EnvBase``; actions are written in
    the env's own encoding (index, one-hot, floats). A gymnasium env under a ``GymEnv`` /
    ``GymWrapper`` (and row-wise transforms) runs as one batch, anything else copy by copy (see the
    module); ``batched=False`` steps every env copy by copy (the reference the batch equals).

    Example:
        >>> from torchrl.envs import GymEnv
        >>> from torchrl_trees import load_oracle
        >>> from torchrl_trees.envs import resolve_env
        >>> env = resolve_env(GymEnv("CartPole-v1"))
        >>> TorchRLRunner().run(load_oracle("cartpole"), env, episodes=1, seed=0).lengths
        tensor([[500]])
    """

    name = "torchrl"

    def __init__(self, batched: bool = True):
        self.batched = batched

    def supports_env(self, env):
        return None if env.kind == "torchrl" else f"{env.spec.name} is not a TorchRL env"

    def start(self, env, n, episodes, seed, **_):
        seeds = episode_seeds(seed, episodes).tolist() * (n // episodes)
        if self.batched:
            first = env.make_one()
            why = why_not_batched(first)
            if why is None:
                try:
                    return _GymBatchEpisodes(env, first, seeds)
                except Exception as err:  # a transform that cannot be cloned or re-parented, ...
                    why = f"building the batch failed ({type(err).__name__}: {err})"
            logger.info("%s: stepping %d TorchRL envs one by one: %s", env.spec.name, n, why)
            first.close()
        return _TorchRLEpisodes(env, seeds)

    def __repr__(self) -> str:
        return f"TorchRLRunner(batched={self.batched})"


def why_not_batched(env) -> str | None:
    """Why the TorchRL env ``env`` cannot run as one batch (:class:`TorchRLRunner`), or ``None``."""
    import gymnasium as gym
    from torchrl.envs import GymEnv, GymWrapper, TransformedEnv

    while isinstance(env, TransformedEnv):
        if type(env) is not TransformedEnv:
            return f"{type(env).__name__} is a subclass of TransformedEnv"
        if (bad := _not_row_wise(env.transform)) is not None:
            return f"its transform {bad} is not known to act row by row"
        env = env.base_env
    if type(env) not in (GymEnv, GymWrapper):
        return f"its base env is a {type(env).__name__}, not a GymEnv or GymWrapper"
    inner = getattr(env, "_env", None)
    checks = (
        (isinstance(inner, gym.Env) and not isinstance(inner, gym.vector.VectorEnv), "it wraps no gymnasium Env"),
        (getattr(env, "wrapper_frame_skip", None) == 1, "it has a frame_skip"),
        (not getattr(env, "from_pixels", False), "it renders pixels"),
        (not env.info_dict_reader, "it reads info dicts"),
        (getattr(env, "_convert_actions_to_numpy", None) is True, "it passes tensors to the env"),
        (getattr(env, "_seed_calls_reset", None) is not False, "its set_seed does not reset"),
        (env.device is None or torch.device(env.device).type == "cpu", "it is not on the CPU"),
        (tuple(env.batch_size) == (), "it is batched"),
        (list(env.observation_spec.keys(True, True)) == ["observation"], "it observes more than 'observation'"),
        (list(env.full_state_spec.keys(True, True)) == [], "it has a state spec"),
        (env.action_keys == ["action"] and env.reward_keys == ["reward"], "its keys are not action / reward"),
        (sorted(env.done_keys) == ["done", "terminated", "truncated"], "its done keys are not done / terminated / truncated"),
    )
    return next((why for ok, why in checks if not ok), None)


def _not_row_wise(transform) -> str | None:
    from torchrl.envs import Compose

    name = type(transform).__name__
    if name not in ROW_WISE_TRANSFORMS or type(transform).__module__.split(".")[0] != "torchrl":
        return name
    if isinstance(transform, Compose):
        return next((bad for t in transform.transforms if (bad := _not_row_wise(t)) is not None), None)
    return None


class _TorchRLEpisodes:
    """The reference: ``n`` copies of the env, each stepped alone."""

    def __init__(self, resolved, seeds):
        from torchrl.data import OneHot

        self.spec, self.n, self.seeds = resolved.spec, len(seeds), seeds
        self.envs = [resolved.make_one() for _ in seeds]
        action_spec = self.envs[0].action_spec
        self.one_hot, self.dtype = isinstance(action_spec, OneHot), action_spec.dtype
        self.tds: list = [None] * self.n

    def reset(self):
        for i, (env, s) in enumerate(zip(self.envs, self.seeds, strict=True)):
            env.set_seed(s)
            self.tds[i] = env.reset()
        self.obs = torch.stack([td["observation"].to(torch.float32) for td in self.tds])
        return self.obs.clone()

    def step(self, action, active):
        from torchrl.envs.utils import step_mdp

        action = check_action(self.spec, action.detach().cpu(), (self.n,), active)
        if self.one_hot:
            action = torch.nn.functional.one_hot(action, self.spec.n_actions)
        action = action.to(self.dtype)
        reward = torch.zeros(self.n, dtype=torch.float64)
        done = torch.zeros(self.n, dtype=torch.bool)
        for i in active.nonzero().reshape(-1).tolist():
            td = self.envs[i].step(self.tds[i].set("action", action[i]))
            nxt = td["next"]
            self.obs[i] = nxt["observation"].to(torch.float32)
            reward[i] = float(nxt["reward"].sum())
            done[i] = bool(nxt["done"].any())
            self.tds[i] = step_mdp(td)
        return self.obs.clone(), reward, done

    def close(self):
        for env in self.envs:
            env.close()


class _GymBatchEpisodes:
    """``n`` gymnasium envs as one batch under the user's transforms (cloned), see the module."""

    def __init__(self, resolved, first, seeds):
        from torchrl.data import OneHot
        from torchrl.envs import TransformedEnv

        self.spec, self.n = resolved.spec, len(seeds)
        transforms, base = [], first
        while isinstance(base, TransformedEnv):
            transforms.append(base.transform)
            base = base.base_env
        self.batch = _gym_batch_class()(base, _gym_copies(base, resolved.make_one, self.n), seeds)
        env = self.batch
        for transform in reversed(transforms):  # the innermost stack first
            env = TransformedEnv(env, transform.clone(), auto_unwrap=False)
        self.env, self.first = env, first
        action_spec = env.action_spec
        self.one_hot, self.dtype = isinstance(action_spec, OneHot), action_spec.dtype
        self.td = None

    def reset(self):
        self.td = self.env.reset()
        return self.td["observation"].to(torch.float32)

    def step(self, action, active):
        from torchrl.envs.utils import step_mdp

        action = check_action(self.spec, action.detach().cpu(), (self.n,), active)
        if self.one_hot:
            action = torch.nn.functional.one_hot(action, self.spec.n_actions)
        self.batch.active = active.numpy()
        td = self.env.step(self.td.set("action", action.to(self.dtype)))
        nxt = td["next"]
        obs = nxt["observation"].to(torch.float32)
        reward = torch.where(active, nxt["reward"].reshape(self.n, -1).sum(-1).to(torch.float64), 0.0)
        done = nxt["done"].reshape(self.n, -1).any(-1) & active
        self.td = step_mdp(td)
        return obs, reward, done

    def close(self):
        self.batch.close()
        self.first.close()


def _gym_copies(base, make_one, n: int) -> list:
    """``n`` fresh copies of the gymnasium env under the ``GymWrapper`` ``base`` (deep copies of it,
    before it was ever reset; envs that cannot be copied: built by ``make_one`` one by one)."""
    from torchrl.envs import TransformedEnv

    try:
        return [copy.deepcopy(base._env) for _ in range(n)]
    except Exception:  # an env holding something that cannot be copied
        envs = []
        for _ in range(n):
            env = make_one()
            while isinstance(env, TransformedEnv):
                env = env.base_env
            envs.append(env._env)
        return envs


@functools.cache
def _gym_batch_class():
    """``GymBatch``, the batched stand-in for a ``GymWrapper`` (an ``EnvBase`` subclass, defined on
    first use: importing this module does not import TorchRL)."""
    from tensordict import TensorDict
    from torchrl.data import Categorical, OneHot
    from torchrl.envs import EnvBase

    class GymBatch(EnvBase):
        """``len(envs)`` gymnasium envs as one TorchRL env of batch size ``[n]`` that stands in for
        ``n`` copies of the ``GymWrapper`` ``template``: its specs, its conversions. ``active`` (set
        before each step) says which envs step; the others keep their observation (reward 0)."""

        def __init__(self, template, envs, seeds):
            n = len(envs)
            super().__init__(device=template.device, batch_size=torch.Size([n]))
            self.full_observation_spec = template.full_observation_spec.expand(n).clone()
            self.full_action_spec = template.full_action_spec.expand(n).clone()
            self.full_reward_spec = template.full_reward_spec.expand(n).clone()
            self.full_done_spec = template.full_done_spec.expand(n).clone()
            self.envs, self.seeds, self.active = envs, [int(s) for s in seeds], np.ones(n, dtype=bool)
            action = template.action_spec
            self.index = isinstance(action, OneHot | Categorical)  # GymWrapper: one Python int each
            self.one_hot = isinstance(action, OneHot)
            obs = self.full_observation_spec["observation"]
            self.obs = torch.zeros(obs.shape, dtype=obs.dtype).numpy()  # the spec's dtype, as encode casts
            self.started = False

        def _reset(self, tensordict=None, **kwargs):
            if self.started:
                raise RuntimeError("each env of the batch runs one episode; it is not reset again")
            self.started = True
            for i, (env, s) in enumerate(zip(self.envs, self.seeds, strict=True)):
                env.reset(seed=s)  # GymWrapper.set_seed(s) resets with the seed,
                self.obs[i] = env.reset()[0]  # then TransformedEnv.reset() resets it again
            flags = np.zeros(len(self.envs), dtype=bool)
            return self._outputs(None, flags, flags)

        def _step(self, tensordict):
            action = tensordict["action"]
            if self.one_hot:
                action = action.long().argmax(-1)
            action = action.reshape(len(self.envs)).tolist() if self.index else action.detach().cpu().numpy()
            n = len(self.envs)
            reward, terminated, truncated = np.zeros(n), np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
            for i in np.flatnonzero(self.active).tolist():
                obs, reward[i], terminated[i], truncated[i], _ = self.envs[i].step(action[i])
                self.obs[i] = obs
            return self._outputs(reward, terminated, truncated)

        def _outputs(self, reward, terminated, truncated):
            """A step's (or, ``reward=None``, the reset's) tensordict, in the specs' dtypes and shapes."""
            def cast(key, value):
                spec = self.full_done_spec[key] if key in self.full_done_spec.keys() else self.full_reward_spec[key]
                return torch.as_tensor(value).to(spec.dtype).reshape(spec.shape)

            out = {"observation": torch.from_numpy(self.obs.copy()),
                   "terminated": cast("terminated", terminated), "truncated": cast("truncated", truncated),
                   "done": cast("done", terminated | truncated)}
            if reward is not None:
                out["reward"] = cast("reward", reward)
            return TensorDict(out, batch_size=self.batch_size)

        def _set_seed(self, seed):
            raise RuntimeError("the batch is seeded env by env from episode_seeds")

        def close(self, *args, **kwargs):
            for env in self.envs:
                env.close()
            super().close(*args, **kwargs)

    return GymBatch


