"""``TorchRLRunner``: ``T × E`` copies of a user's TorchRL env (``backend="auto"`` only), stepped one by one."""

from __future__ import annotations

import torch

from torchrl_trees.envs.actions import check_action
from torchrl_trees.rollout.loop import SteppedRunner
from torchrl_trees.rollout.runner import episode_seeds


class TorchRLRunner(SteppedRunner):
    """``n = T × E`` copies (``make_one``) of an unbatched TorchRL ``EnvBase``, stepped one by one
    (as slow as that env); actions are written in the env's own encoding (index, one-hot, floats).

    Example:
        >>> from torchrl.envs import GymEnv
        >>> from torchrl_trees import load_oracle
        >>> from torchrl_trees.envs import resolve_env
        >>> env = resolve_env(GymEnv("CartPole-v1"))
        >>> TorchRLRunner().run(load_oracle("cartpole"), env, episodes=1, seed=0).lengths
        tensor([[500]])
    """

    name = "torchrl"

    def supports_env(self, env):
        return None if env.kind == "torchrl" else f"{env.spec.name} is not a TorchRL env"

    def start(self, env, n, episodes, seed, **_):
        return _TorchRLEpisodes(env, episode_seeds(seed, episodes).tolist() * (n // episodes))


class _TorchRLEpisodes:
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
