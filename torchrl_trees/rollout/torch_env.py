"""``TorchRunner`` (``backend="torch"``): the registry's pure-torch envs, ``T × E`` of them as one batch."""

from __future__ import annotations

import torch
from tensordict import TensorDict

from torchrl_trees.envs import make_env
from torchrl_trees.envs.factory import TORCH_ENVS
from torchrl_trees.rollout.loop import SteppedRunner


class TorchRunner(SteppedRunner):
    """One batched :class:`~torchrl_trees.envs.BatchedEnv` of ``n = T × E`` envs on ``device``; episode
    ``e`` starts from the ``e``-th of ``make_env(name, backend="torch", seed=seed).sample_initial_state(E)``.

    Example:
        >>> from torchrl_trees import load_oracle
        >>> from torchrl_trees.envs import resolve_env
        >>> TorchRunner().run(load_oracle("cartpole"), resolve_env("cartpole"), episodes=2, seed=0).returns
        tensor([[500., 500.]], dtype=torch.float64)
    """

    name = "torch"

    def supports_env(self, env):
        if env.kind != "registry" or env.spec.name not in TORCH_ENVS:
            return (f"{env.spec.name!r} has no pure-torch implementation; use backend='gym' (or 'auto'). "
                    f"Torch envs exist for: {', '.join(sorted(TORCH_ENVS))}")
        return None

    def start(self, env, n, episodes, seed, *, device, **_):
        return _TorchEpisodes(make_env(env.spec.name, batch_size=n, backend="torch", device=device, seed=seed),
                              n, episodes)


class _TorchEpisodes:
    def __init__(self, env, n, episodes):
        self.env, self.n, self.episodes = env, n, episodes

    def reset(self):
        states = self.env.sample_initial_state(self.episodes).repeat(self.n // self.episodes, 1)
        return self.env.reset(TensorDict(state=states, batch_size=[self.n]), set_state=True)["observation"]

    def step(self, action, active):
        device = self.env.device
        obs, reward, done = self.env.step_tensors(action.to(device), active.to(device))
        return obs, reward.to("cpu", torch.float64), done.cpu()

    def close(self):
        pass
