"""Oracle checkpoints: plain metadata + tensors, written atomically, loaded with ``weights_only=True``.

A checkpoint is a ``dict``::

    {"format": "torchrl_trees.oracle", "version": 1,
     "env": "pendulum", "algorithm": "sac",
     "architecture": {...},          # OracleNet(**architecture)
     "state_dict": {name: tensor},   # the OracleNet's parameters and normalisation buffers
     "metadata": {...}}              # frames, wall_time_s, eval_return_mean/std, num_parameters, ...

The shipped ones live in ``torchrl_trees/oracles/zoo/<env>.pt``.
"""

from __future__ import annotations

import os
from itertools import pairwise
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule

from torchrl_trees._io import MiB, atomic_write, check_finite, safe_torch_load
from torchrl_trees.envs.registry import ENVS, EnvSpec, get_spec
from torchrl_trees.oracles.actor import env_action_spec, oracle_actor
from torchrl_trees.oracles.networks import OracleNet

__all__ = ["BENCHMARK_SEED", "MAX_CHECKPOINT_BYTES", "MAX_HIDDEN_LAYERS", "MIN_RETURNS", "ZOO_DIR",
           "load_checkpoint", "load_oracle", "save_checkpoint", "zoo_path"]

FORMAT = "torchrl_trees.oracle"
VERSION = 1
ZOO_DIR = Path(__file__).resolve().parent / "zoo"
# A checkpoint file may be hostile: it is bounded before torch reads it (the shipped ones take under
# 300 kB; an OracleNet of 2 x 1024 hidden units about 5 MB), and its architecture may not declare
# more weights than the file stores (so OracleNet(**architecture) allocates no more than that).
MAX_CHECKPOINT_BYTES = 64 * MiB
MAX_HIDDEN_LAYERS = 64

# The minimum mean return over 100 unseen-seed episodes a shipped oracle must reach: the level of the
# paper's own oracles measured with gymnasium 1.4, or of an SB3 TD3 for pendulum; for the control envs
# beyond the paper, that of SB3 / RL-Zoo-class agents (a zoo checkpoint may be missing for these).
MIN_RETURNS = {
    "acrobot": -75.0,
    "cartpole": 495.0,
    "cartpole_swingup": 850.0,
    "lunarlander": 240.0,
    "mountaincar": -106.0,
    "mountaincar_continuous": 92.0,
    "pendulum": -155.0,
    # beyond the paper (#25): what SB3 / RL-Zoo-class agents reach
    "inverted_pendulum": 1000.0,
    "inverted_double_pendulum": 9300.0,
    "swimmer": 300.0,
    "hopper": 3000.0,
    "half_cheetah": 5000.0,
    "walker2d": 3000.0,
    "lunarlander_continuous": 250.0,
    "bipedal_walker": 280.0,
}
# The seed of the shipped oracles' benchmark episodes (examples/train_oracle.py, benchmarks/oracles.py);
# training never uses it.
BENCHMARK_SEED = 1_000_000


def zoo_path(env: str) -> Path:
    """Path of the shipped checkpoint of ``env`` (it may not exist yet)."""
    return ZOO_DIR / f"{get_spec(env).name}.pt"


def save_checkpoint(
    path: str | os.PathLike, net: OracleNet, *, env: str, algorithm: str, metadata: dict
) -> Path:
    """Write ``net`` as an oracle checkpoint for ``env`` to ``path`` atomically (temp file + rename).

    Example:
        >>> import tempfile, os
        >>> net = OracleNet(4, 2, hidden=(8,))
        >>> p = save_checkpoint(os.path.join(tempfile.mkdtemp(), "c.pt"), net, env="cartpole",
        ...                     algorithm="ppo", metadata={"frames": 0})
        >>> load_oracle(p).module[0].architecture["out_dim"]
        2
    """
    spec = get_spec(env)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "env": spec.name,
        "algorithm": str(algorithm),
        "architecture": net.architecture,
        "state_dict": {k: v.detach().cpu().clone() for k, v in net.state_dict().items()},
        "metadata": _plain(dict(metadata)),
    }
    return atomic_write(path, lambda f: torch.save(payload, f))


def _plain(value):
    """``value`` as plain Python values (what ``torch.load(weights_only=True)`` accepts)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, bool) or value is None:
        return value
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        return float(value)
    if isinstance(value, torch.Tensor):
        return value.detach().cpu().clone()
    return str(value)


def load_checkpoint(path: str | os.PathLike) -> dict:
    """Read and validate an oracle checkpoint (``weights_only=True``); return its dict."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"oracle checkpoint {str(path)!r} does not exist")
    ckpt = safe_torch_load(str(path), max_bytes=MAX_CHECKPOINT_BYTES,
                           what="oracle checkpoint (re-create it with examples/train_oracle.py "
                                "or save_checkpoint())")
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise ValueError(
            f"{str(path)!r} is a torch file but not a torchrl_trees oracle checkpoint "
            f"(expected a dict with format={FORMAT!r})"
        )
    if ckpt.get("version") != VERSION:
        raise ValueError(f"{str(path)!r} has checkpoint version {ckpt.get('version')}, expected {VERSION}")
    missing = {"env", "algorithm", "architecture", "state_dict", "metadata"} - set(ckpt)
    if missing:
        raise ValueError(f"{str(path)!r} lacks the checkpoint entries {sorted(missing)}")
    state_dict, arch = ckpt["state_dict"], ckpt["architecture"]
    if not isinstance(state_dict, dict) or not all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state_dict.items()
    ):
        raise ValueError(f"{str(path)!r}: its state_dict is not a mapping of names to tensors")
    if not isinstance(arch, dict):
        raise ValueError(f"{str(path)!r}: its architecture is not a mapping (OracleNet's arguments)")
    check_finite(state_dict, lambda key: f"{str(path)!r}: tensor {key!r} of its state_dict", "the training "
                 "diverged or the file is corrupt, and the oracle's actions would be meaningless")
    return ckpt


def load_oracle(
    name_or_path: str | os.PathLike, *, env=None, device: str | torch.device = "cpu"
) -> TensorDictModule:
    """Load a deterministic oracle actor: a shipped one by env name, or a checkpoint file.

    Args:
        name_or_path: a short env name (``"pendulum"``: the shipped zoo checkpoint) or a path.
        env: the environment the actor will act in. A registry name: the checkpoint must be for it
            (another env raises ``ValueError``); defaults to ``name_or_path`` when that is an env
            name. Any other env :func:`~torchrl_trees.envs.resolve_env` accepts (a TorchRL
            ``GymEnv``, a gymnasium id such as ``"CartPole-v0"``, ...): its observation and action
            spaces must match the checkpoint's env, and the actor writes actions in its encoding
            (one-hot for TorchRL's default ``GymEnv``; see :func:`~torchrl_trees.oracles.oracle_actor`).
        device: where the actor's parameters live.

    Returns:
        A :class:`torchrl.modules.Actor` ``"observation" [*B, D]`` -> ``"action"`` (for a registry env:
        int64 ``[*B]`` for discrete envs, float32 ``[*B, A]`` clipped to the bounds for continuous
        ones; ``actor.spec["action"]`` is the encoding), in eval mode, with the checkpoint's ``env``,
        ``algorithm``, ``architecture`` and ``metadata`` in ``actor.oracle_info``.

    Example:
        >>> from tensordict import TensorDict
        >>> actor = load_oracle("pendulum")
        >>> actor(TensorDict(observation=torch.zeros(4, 3), batch_size=[4]))["action"].shape
        torch.Size([4, 1])
    """
    if isinstance(name_or_path, str) and name_or_path in ENVS:
        path = zoo_path(name_or_path)
        env = name_or_path if env is None else env
        if not path.is_file():
            raise FileNotFoundError(
                f"no shipped oracle for {name_or_path!r} (expected {str(path)!r}); train one with "
                f"`python examples/train_oracle.py env={name_or_path}` or pass a checkpoint path"
            )
    else:
        path = Path(name_or_path)
    ckpt = load_checkpoint(path)
    if ckpt["env"] not in ENVS:
        raise ValueError(f"{str(path)!r} is for the unknown environment {ckpt['env']!r}")
    spec = get_spec(ckpt["env"])
    target = spec  # a registry env (or none): the library's index actions
    if (isinstance(env, str) and env in ENVS) or (isinstance(env, EnvSpec) and env.registered):
        if (name := get_spec(env).name) != ckpt["env"]:
            raise ValueError(f"{str(path)!r} is an oracle for {ckpt['env']!r}, not for {name!r}; "
                             f"load the checkpoint trained on {name!r} instead")
    elif env is not None:
        _check_same_spaces(path, spec, env_action_spec(env)[0])
        target = env
    arch = dict(ckpt["architecture"])
    if arch.get("obs_dim") != spec.observation_dim:
        raise ValueError(
            f"{str(path)!r}: architecture obs_dim={arch.get('obs_dim')} does not match "
            f"{spec.name!r} (D={spec.observation_dim})"
        )
    _check_architecture_size(path, arch, ckpt["state_dict"])
    try:
        net = OracleNet(**arch)
        net.load_state_dict(ckpt["state_dict"])
    except (TypeError, RuntimeError) as err:
        raise ValueError(f"{str(path)!r}: weights do not match the stored architecture: {err}") from err
    actor = oracle_actor(net, target).to(device)
    actor.oracle_info = {k: ckpt[k] for k in ("env", "algorithm", "architecture", "metadata")}
    return actor


def _check_architecture_size(path, arch: dict, state_dict: dict) -> None:
    """Refuse an architecture that declares more weights than the file stores, before building it.

    ``OracleNet(hidden=[10**9])`` would allocate gigabytes that ``load_state_dict`` then refuses.
    """
    hidden = arch.get("hidden", (256, 256))  # OracleNet's default
    widths = [arch.get("obs_dim"), *hidden, arch.get("out_dim")] if isinstance(hidden, list | tuple) else None
    if widths is None or len(widths) > MAX_HIDDEN_LAYERS + 2 or not all(
        isinstance(w, int) and not isinstance(w, bool) and w >= 1 for w in widths
    ):
        shown = repr(hidden) if len(repr(hidden)) < 200 else f"{repr(hidden)[:200]}..."
        raise ValueError(
            f"{str(path)!r}: architecture hidden={shown} (obs_dim={arch.get('obs_dim')!r}, "
            f"out_dim={arch.get('out_dim')!r}) is not a list of at most {MAX_HIDDEN_LAYERS} "
            "(MAX_HIDDEN_LAYERS) positive layer widths"
        )
    declared = sum(a * b + b for a, b in pairwise(widths))
    stored = sum(t.numel() for t in state_dict.values())
    if declared > stored:
        raise ValueError(
            f"{str(path)!r}: weights do not match the stored architecture: it declares "
            f"{declared:,} weights but the file stores {stored:,} (checked before building it)"
        )


def _check_same_spaces(path, trained: EnvSpec, target: EnvSpec) -> None:
    """Refuse to run an oracle trained on ``trained`` in an env ``target`` of other spaces."""
    what = f"{str(path)!r} (an oracle for {trained.name!r}) in {target.name!r}"
    if target.observation_dim != trained.observation_dim:
        raise ValueError(f"{what}: observation dimension {target.observation_dim} != "
                         f"{trained.observation_dim}; is the env another task?")
    if (target.discrete, target.n_actions, target.action_dim) != (
            trained.discrete, trained.n_actions, trained.action_dim):
        raise ValueError(f"{what}: the env's actions ({target.n_actions or target.action_dim} "
                         f"{'discrete' if target.discrete else 'continuous'}) differ from the oracle's "
                         f"({trained.n_actions or trained.action_dim} "
                         f"{'discrete' if trained.discrete else 'continuous'})")
