"""``from_sb3``: SB3 checkpoints as TorchRL actors, checked against SB3's own recorded actions.

References, none of them ``from_sb3`` itself:
- ``tests/data/<name>.npz``: SB3's ``predict(obs, deterministic=True)`` recorded by
  ``scripts/make_sb3_fixture.py`` (SB3 2.9 loading each zip) on a Halton point set rebuilt here;
- a numpy float64 forward pass written from SB3's architecture definitions, on the raw tensors;
- gymnasium episodes (returns of the paper's checkpoints) and the equations of SB3's rescaling.
"""

from __future__ import annotations

import io
import logging
import os
import zipfile
from fractions import Fraction
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from sb3_zips import copy_zip
from tensordict import TensorDict

from torchrl_trees.envs import ENVS
from torchrl_trees.experiment import CONF_DIR
from torchrl_trees.oracles.sb3 import SB3FormatError, from_sb3, read_sb3

DATA = Path(__file__).resolve().parents[1] / "data"
REPO = Path(__file__).resolve().parents[2]
PAPER_DIR = Path(os.environ.get("TORCHRL_TREES_SB3_DATA", REPO.parent / "shared" / "data" / "sb3"))
needs_paper = pytest.mark.skipif(
    not (PAPER_DIR / "cp_ppo.zip").is_file(),
    reason=f"the paper's SB3 checkpoints are not at {PAPER_DIR} (set TORCHRL_TREES_SB3_DATA)",
)

# name -> (env, policy family, hidden activation the checkpoint was trained with)
TINY = {
    "td3_pendulum": ("pendulum", "td3", "relu"),
    "sac_pendulum": ("pendulum", "sac", "relu"),
    "sac_sde_pendulum": ("pendulum", "sac", "relu"),
    "ppo_pendulum": ("pendulum", "actor_critic", "relu"),
    "a2c_cartpole": ("cartpole", "actor_critic", "elu"),
}
PAPER = {
    "cp_ppo": ("cartpole", "actor_critic", "tanh"),
    "mc_dqn": ("mountaincar", "dqn", "relu"),
    "ab_dqn": ("acrobot", "dqn", "relu"),
}


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Small matmuls: one thread avoids oversubscribing the cores (restored afterwards)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def zip_path(name: str) -> Path:
    return (DATA if name in TINY else PAPER_DIR) / f"{name}.zip"


# ---------------------------------------------------------------- independent references


def halton(n: int, d: int) -> np.ndarray:
    """Halton points 1..n in [0, 1)^d (same sequence as scripts/make_sb3_fixture.py)."""
    primes = (2, 3, 5, 7, 11, 13, 17, 19)
    out = np.empty((n, d))
    for j in range(d):
        i, f, r = np.arange(1, n + 1), 1.0, np.zeros(n)
        while (i > 0).any():
            f /= primes[j]
            r += f * (i % primes[j])
            i //= primes[j]
        out[:, j] = r
    return out


def recorded(name: str) -> tuple[np.ndarray, np.ndarray]:
    """The observations SB3 saw and the actions it predicted for them."""
    rec = np.load(DATA / f"{name}.npz")
    n = rec["actions"].shape[0]
    obs = (rec["low"] + (rec["high"] - rec["low"]) * halton(n, rec["low"].size)).astype(np.float32)
    np.testing.assert_array_equal(obs[: len(rec["obs_head"])], rec["obs_head"])
    return obs, rec["actions"]


ACT = {
    "relu": lambda x: np.maximum(x, 0.0),
    "tanh": np.tanh,
    "elu": lambda x: np.where(x > 0, x, np.expm1(np.minimum(x, 0.0))),
}


def raw_tensors(path: Path) -> dict[str, np.ndarray]:
    with zipfile.ZipFile(path) as z:
        sd = torch.load(io.BytesIO(z.read("policy.pth")), weights_only=True)
    return {k: v.double().numpy() for k, v in sd.items()}


def np_mlp(x, sd, prefix, act, last_act):
    """SB3's create_mlp: Linear layers at Sequential indices 0, 2, 4, ..., activation between."""
    idx = sorted({int(k[len(prefix):].split(".")[0]) for k in sd if k.startswith(prefix)})
    for n, i in enumerate(idx):
        x = x @ sd[f"{prefix}{i}.weight"].T + sd[f"{prefix}{i}.bias"]
        if last_act or n < len(idx) - 1:
            x = act(x)
    return x


def np_policy(path: Path, family: str, activation: str, obs: np.ndarray, low=None, high=None,
              clip_mean=2.0):
    """SB3's deterministic network output, in float64 numpy: scores, or the action."""
    sd, act, x = raw_tensors(path), ACT[activation], obs.astype(np.float64)
    if family == "dqn":
        return np_mlp(x, sd, "q_net.q_net.", act, False)
    if family == "actor_critic":
        h = np_mlp(x, sd, "mlp_extractor.shared_net.", act, True)
        h = np_mlp(h, sd, "mlp_extractor.policy_net.", act, True)
        return h @ sd["action_net.weight"].T + sd["action_net.bias"]  # logits / Gaussian mean
    if family == "td3":
        y = np.tanh(np_mlp(x, sd, "actor.mu.", act, False))
    else:  # sac: tanh(mu(latent_pi(x))); gSDE clips mu to ±clip_mean (SB3 default 2) first
        h = np_mlp(x, sd, "actor.latent_pi.", act, True)
        if "actor.mu.weight" in sd:
            y = np.tanh(h @ sd["actor.mu.weight"].T + sd["actor.mu.bias"])
        else:
            y = np.tanh(np.clip(h @ sd["actor.mu.0.weight"].T + sd["actor.mu.0.bias"], -clip_mean, clip_mean))
    return low + 0.5 * (y + 1.0) * (high - low)  # SB3 unscale_action


def act(actor, obs: np.ndarray) -> np.ndarray:
    td = TensorDict(observation=torch.as_tensor(obs), batch_size=obs.shape[:-1])
    return actor(td)["action"].numpy()


def assert_greedy_matches(actions: np.ndarray, scores: np.ndarray) -> None:
    """``actions`` are the argmax of ``scores`` wherever the best two are not a float32 near-tie."""
    top2 = np.sort(scores, axis=-1)[:, -2:]
    clear = (top2[:, 1] - top2[:, 0]) > 1e-4 * np.maximum(1.0, np.abs(top2[:, 1]))
    assert clear.mean() > 0.99
    np.testing.assert_array_equal(actions[clear], scores.argmax(-1)[clear])


# ---------------------------------------------------------------- equality with SB3


@pytest.mark.parametrize("name", sorted(TINY))
def test_tiny_fixture_matches_sb3_predict(name):
    env, family, activation = TINY[name]
    obs, sb3_actions = recorded(name)
    actor = from_sb3(zip_path(name), env=env)
    ours = act(actor, obs)
    assert actor.oracle_info["architecture"]["family"] == family
    if ENVS[env].discrete:
        assert ours.dtype == np.int64 and ours.shape == (len(obs),)
        np.testing.assert_array_equal(ours, sb3_actions)
        assert_greedy_matches(ours, np_policy(zip_path(name), family, activation, obs))
    else:
        low, high = np.array(ENVS[env].action_low), np.array(ENVS[env].action_high)
        assert ours.dtype == np.float32 and ours.shape == (len(obs), 1)
        np.testing.assert_allclose(ours, sb3_actions, rtol=0, atol=1e-5)
        ref = np_policy(zip_path(name), family, activation, obs, low, high)
        np.testing.assert_allclose(ours, np.clip(ref, low, high), rtol=0, atol=1e-5)
        assert (ours >= low).all() and (ours <= high).all()
        assert len(np.unique(ours)) > 10  # a real function of the observation, not a constant


@needs_paper
@pytest.mark.parametrize("name", sorted(PAPER))
def test_paper_checkpoint_matches_sb3_on_10000_observations(name):
    env, family, activation = PAPER[name]
    obs, sb3_actions = recorded(name)
    assert obs.shape[0] == 10_000
    ckpt = read_sb3(zip_path(name))
    assert ckpt.family == family and ckpt.n_actions == ENVS[env].n_actions
    ours = act(from_sb3(zip_path(name), env=env), obs)
    np.testing.assert_array_equal(ours, sb3_actions)
    assert len(np.unique(ours)) > 1
    assert_greedy_matches(ours, np_policy(zip_path(name), family, activation, obs))


def test_sb3_1x_shared_layers_are_applied_before_the_policy_layers(tmp_path):
    # SB3 < 1.8 net_arch=[16, dict(pi=[], vf=[])] stores the layer as mlp_extractor.shared_net.0;
    # moving a2c_cartpole's only policy layer there keeps SB3's function, so SB3's actions hold.
    path = rewrite(
        zip_path("a2c_cartpole"), tmp_path,
        tensors=lambda sd: {k.replace("policy_net.", "shared_net."): v for k, v in sd.items()
                            if not k.startswith("mlp_extractor.value_net.")},
    )
    assert any(k.startswith("mlp_extractor.shared_net.") for k in read_sb3(path).state_dict)
    obs, sb3_actions = recorded("a2c_cartpole")
    np.testing.assert_array_equal(act(from_sb3(path, env="cartpole"), obs), sb3_actions)


# ---------------------------------------------------------------- returns of the paper's oracles


def mean_return(actor, gym_id: str, episodes: int = 100, seed: int = 0) -> float:
    """Mean undiscounted return of ``episodes`` gymnasium episodes, one per sub-env."""
    envs = gym.make_vec(gym_id, num_envs=episodes, vectorization_mode="sync")
    obs, _ = envs.reset(seed=seed)
    total, alive = np.zeros(episodes), np.ones(episodes, dtype=bool)
    with torch.no_grad():
        while alive.any():
            action = act(actor, obs.astype(np.float32))
            obs, reward, terminated, truncated, _ = envs.step(action)
            total += reward * alive
            alive &= ~(terminated | truncated)
    envs.close()
    return float(total.mean())


@needs_paper
@pytest.mark.parametrize("name", sorted(PAPER))
def test_paper_checkpoint_return_over_100_episodes(name):
    env = PAPER[name][0]
    spec = ENVS[env]
    result = mean_return(from_sb3(zip_path(name), env=env), spec.gym_id)
    sb3 = float(np.load(DATA / f"{name}.npz")["sb3_mean_return"])  # SB3's own evaluate_policy
    logging.getLogger(__name__).info("%s: mean return %.2f (SB3 %.2f)", name, result, sb3)
    assert result >= spec.reward_threshold, f"{name}: {result:.2f} < solved {spec.reward_threshold}"
    assert abs(result - sb3) <= max(10.0, 0.1 * abs(sb3))  # same policy, other episode seeds


# ---------------------------------------------------------------- the actor's contract


def test_actor_accepts_any_batch_shape_and_env_none_agrees():
    path = zip_path("td3_pendulum")
    actor, bare = from_sb3(path, env="pendulum"), from_sb3(path)
    obs, sb3_actions = recorded("td3_pendulum")
    assert act(actor, obs[0]).shape == (1,)
    batched = act(actor, obs[:12].reshape(3, 4, 3))
    np.testing.assert_allclose(batched.reshape(12, 1), sb3_actions[:12], atol=1e-5)
    np.testing.assert_array_equal(act(bare, obs), act(actor, obs))
    assert bare.oracle_info["env"] is None and actor.oracle_info["env"] == "pendulum"
    assert actor.oracle_info["algorithm"] == "sb3-td3"
    assert not any(p.requires_grad for p in actor.parameters())
    discrete = from_sb3(zip_path("a2c_cartpole"))
    assert act(discrete, recorded("a2c_cartpole")[0][:2]).dtype == np.int64


def test_actor_drives_a_torchrl_env():
    from torchrl_trees.envs import make_env

    env = make_env("cartpole", backend="gym", seed=0)
    rollout = env.rollout(20, policy=from_sb3(zip_path("a2c_cartpole"), env="cartpole"))
    assert rollout["action"].dtype == torch.int64 and rollout["action"].shape == (20,)


def test_asymmetric_action_bounds_follow_sb3_unscale_equation(tmp_path):
    # Same network, action space [0, 6] instead of [-2, 2]: SB3 maps tanh output t in [-1, 1]
    # to low + (t + 1) / 2 * (high - low), so the actions move by that affine map.
    path = rewrite(zip_path("td3_pendulum"), tmp_path,
                   data=lambda d: set_box(d, "action_space", "[0.]", "[6.]"))
    obs, sb3_actions = recorded("td3_pendulum")
    t = (sb3_actions.astype(np.float64) + 2.0) / 4.0 * 2.0 - 1.0
    np.testing.assert_allclose(act(from_sb3(path), obs), 0.0 + (t + 1.0) / 2.0 * 6.0, atol=5e-5)
    with pytest.raises(ValueError, match="action bounds"):
        from_sb3(path, env="pendulum")


def test_squashed_policy_with_unbounded_actions_is_refused(tmp_path):
    path = rewrite(zip_path("sac_pendulum"), tmp_path,
                   data=lambda d: set_box(d, "action_space", "[-inf]", "[inf]"))
    with pytest.raises(SB3FormatError, match="finite action bounds"):
        from_sb3(path)


def test_ppo_box_actions_are_clipped_gaussian_means():
    obs, _ = recorded("ppo_pendulum")
    mean = np_policy(zip_path("ppo_pendulum"), "actor_critic", "relu", obs * 40)  # push outside
    ours = act(from_sb3(zip_path("ppo_pendulum"), env="pendulum"), obs * 40)
    assert (np.abs(mean) > 2).any()
    np.testing.assert_allclose(ours[:, 0], np.clip(mean[:, 0], -2, 2), atol=1e-4)


@pytest.mark.parametrize("clip_mean", [None, 0.5])
def test_sac_gsde_mean_is_clipped_before_tanh(clip_mean):
    obs = recorded("sac_sde_pendulum")[0] * 40  # far out: |mu| exceeds the clip
    path, low, high = zip_path("sac_sde_pendulum"), np.array([-2.0]), np.array([2.0])
    clipped = np_policy(path, "sac", "relu", obs, low, high, clip_mean=clip_mean or 2.0)
    unclipped = np_policy(path, "sac", "relu", obs, low, high, clip_mean=np.inf)
    assert np.abs(clipped - unclipped).max() > 1e-3
    ours = act(from_sb3(path, env="pendulum", clip_mean=clip_mean), obs)
    np.testing.assert_allclose(ours, clipped, atol=1e-5)


# ---------------------------------------------------------------- activation and overrides


def test_activation_is_read_from_the_checkpoint_and_can_be_overridden(tmp_path):
    obs, sb3_actions = recorded("ppo_pendulum")  # trained with activation_fn=nn.ReLU
    stripped = rewrite(zip_path("ppo_pendulum"), tmp_path, data=lambda d: drop_activation(d))
    default = act(from_sb3(stripped, env="pendulum"), obs)  # SB3's PPO default: Tanh
    tanh_ref = np_policy(zip_path("ppo_pendulum"), "actor_critic", "tanh", obs)
    np.testing.assert_allclose(default[:, 0], np.clip(tanh_ref[:, 0], -2, 2), atol=1e-5)
    assert np.abs(default - sb3_actions).max() > 1e-2
    for override in ("ReLU", "relu", torch.nn.ReLU, torch.nn.ReLU()):
        fixed = act(from_sb3(stripped, env="pendulum", activation=override), obs)
        np.testing.assert_allclose(fixed, sb3_actions, atol=1e-5)


def test_unknown_or_custom_activation_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="unknown activation"):
        from_sb3(zip_path("ppo_pendulum"), activation="swishy")
    custom = rewrite(zip_path("ppo_pendulum"), tmp_path,
                     data=lambda d: set_activation(d, "<class 'mypkg.layers.Swish'>"))
    with pytest.raises(ValueError, match="activation="):
        from_sb3(custom)
    from_sb3(custom, activation="SiLU")  # the override makes it loadable


def test_vecnormalize_statistics_follow_sb3_normalize_obs_equation(tmp_path):
    # SB3 VecNormalize: clip((obs - mean) / sqrt(var + eps), -clip_obs, clip_obs) before the policy.
    obs, _ = recorded("td3_pendulum")
    mean, var = np.array([0.1, -0.2, 1.0]), np.array([0.25, 0.5, 4.0])
    normed = np.clip((obs.astype(np.float64) - mean) / np.sqrt(var + 1e-8), -1.5, 1.5)
    plain = from_sb3(zip_path("td3_pendulum"))
    expected = act(plain, normed.astype(np.float32))
    stats = dict(mean=mean, var=var, clip_obs=1.5)
    np.savez(tmp_path / "obs_norm.npz", **stats)
    for spec in (stats, tmp_path / "obs_norm.npz", str(tmp_path / "obs_norm.npz")):
        actor = from_sb3(zip_path("td3_pendulum"), env="pendulum", obs_normalization=spec)
        np.testing.assert_allclose(act(actor, obs), expected, atol=1e-6)
    assert np.abs(expected - act(plain, obs)).max() > 1e-2  # the normalisation matters
    with pytest.raises(ValueError, match="2 entries, the checkpoint observes 3"):
        from_sb3(zip_path("td3_pendulum"), obs_normalization=dict(mean=[0, 0], var=[1, 1]))
    with pytest.raises(ValueError, match="'mean' and 'var'"):
        from_sb3(zip_path("td3_pendulum"), obs_normalization=dict(mean=[0, 0, 0]))
    with pytest.raises(ValueError, match="var >= 0"):
        from_sb3(zip_path("td3_pendulum"), obs_normalization=dict(mean=[0] * 3, var=[-1] * 3))


def test_rl_zoo_vecnormalize_file_beside_the_zip_is_read_or_refused(tmp_path):
    # RL Zoo layout: <run>/<Env>.zip and <run>/<Env>/vecnormalize.pkl. A TD3 zip cannot tell whether
    # it trained normalised: the file beside it is read (safely), and one that is no such file refused.
    zipped = tmp_path / "Pendulum-v1.zip"
    zipped.write_bytes(zip_path("td3_pendulum").read_bytes())
    (tmp_path / "Pendulum-v1").mkdir()
    (tmp_path / "Pendulum-v1" / "vecnormalize.pkl").write_bytes(b"not a pickle")
    with pytest.raises(ValueError, match=r"vecnormalize\.pkl' is not a VecNormalize file"):
        from_sb3(zipped, env="pendulum")
    assert not from_sb3(zipped, env="pendulum", obs_normalization=False).oracle_info["architecture"]["obs_normalization"]
    (tmp_path / "Pendulum-v1" / "vecnormalize.pkl").write_bytes((DATA / "ppo_norm_pendulum" / "vec_normalize.pkl").read_bytes())
    assert from_sb3(zipped, env="pendulum").oracle_info["architecture"]["obs_normalization"]


def test_statistics_beside_a_ppo_zip_trained_without_them_are_not_applied(tmp_path, caplog):
    zipped = tmp_path / "agent.zip"
    zipped.write_bytes(zip_path("ppo_pendulum").read_bytes())  # PPO: the zip says it was not normalised
    (tmp_path / "vec_normalize.pkl").write_bytes((DATA / "ppo_norm_pendulum" / "vec_normalize.pkl").read_bytes())
    with caplog.at_level(logging.WARNING, logger="torchrl_trees.oracles.sb3"):
        actor = from_sb3(zipped, env="pendulum")
    assert not actor.oracle_info["architecture"]["obs_normalization"]
    assert "not trained inside VecNormalize" in caplog.text


def test_squash_output_override_only_for_actor_critic_box_policies():
    with pytest.raises(ValueError, match="squash_output only applies"):
        from_sb3(zip_path("a2c_cartpole"), squash_output=True)
    with pytest.raises(ValueError, match="squash_output only applies"):
        from_sb3(zip_path("td3_pendulum"), squash_output=False)
    with pytest.raises(ValueError, match="needs a gSDE"):
        from_sb3(zip_path("ppo_pendulum"), squash_output=True)


# ---------------------------------------------------------------- errors


def test_not_an_sb3_checkpoint(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        from_sb3(tmp_path / "missing.zip")
    text = tmp_path / "model.zip"
    text.write_text("hello")
    with pytest.raises(SB3FormatError, match="not a zip"):
        from_sb3(text)
    other = tmp_path / "other.zip"
    with zipfile.ZipFile(other, "w") as z:
        z.writestr("readme.txt", "x")
    with pytest.raises(SB3FormatError, match=r"lacks data and policy\.pth"):
        from_sb3(other)
    bad_json = rewrite(zip_path("td3_pendulum"), tmp_path, raw_data=b"\x80not json")
    with pytest.raises(SB3FormatError, match="not JSON"):
        from_sb3(bad_json)


def test_policy_pth_with_pickled_objects_is_refused(tmp_path):
    path = rewrite(zip_path("td3_pendulum"), tmp_path,
                   tensors=lambda sd: {**sd, "evil": Fraction(1, 3)})
    with pytest.raises(SB3FormatError, match="never unpickled") as err:
        from_sb3(path)
    assert "weights_only" not in str(err.value)  # never advise unsafe loading


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (dict(data=lambda d: set_policy_class(d, "ActorCriticCnnPolicy")), "CNN"),
        (dict(tensors=lambda sd: {**sd, "features_extractor.cnn.0.weight": torch.zeros(8, 1, 3, 3)}),
         "CNN"),
        (dict(tensors=lambda sd: {**sd, "lstm_actor.weight_ih_l0": torch.zeros(4, 4)}), "recurrent"),
        (dict(data=lambda d: set_policy_class(d, "RecurrentActorCriticPolicy")), "recurrent"),
        (dict(data=lambda d: set_type(d, "observation_space", "gymnasium.spaces.dict.Dict")),
         "dict/tuple observations"),
        (dict(data=lambda d: set_type(d, "action_space", "gymnasium.spaces.multi_discrete.MultiDiscrete")),
         "MultiDiscrete"),
        (dict(tensors=lambda sd: {**sd, "features_extractor.linear.weight": torch.zeros(3, 3)}),
         "features extractor"),
        (dict(tensors=lambda sd: {k.replace("mlp_extractor.policy_net.2.", "mlp_extractor.policy_net.3."): v
                                  for k, v in sd.items()}), "pattern"),
        (dict(tensors=lambda sd: {"quantile_net.quantile_net.0.weight": torch.zeros(3, 3)}), "sb3-contrib"),
    ],
)
def test_unsupported_policies_are_clear_errors(tmp_path, change, message):
    path = rewrite(zip_path("ppo_pendulum"), tmp_path, **change)
    with pytest.raises(SB3FormatError, match=message):
        from_sb3(path)


@pytest.mark.parametrize(
    ("name", "env", "message"),
    [
        ("a2c_cartpole", "pendulum", "observation shape"),
        ("a2c_cartpole", "cartpole_swingup", "observation shape"),
        ("td3_pendulum", "acrobot", "observation shape"),
        ("ppo_pendulum", "cartpole", "observation shape"),
    ],
)
def test_space_mismatch_with_the_env_is_a_clear_error(name, env, message):
    with pytest.raises(ValueError, match=message):
        from_sb3(zip_path(name), env=env)


@needs_paper
def test_discrete_checkpoint_on_a_continuous_env_is_refused():
    with pytest.raises(ValueError, match="discrete actions, the env continuous"):
        from_sb3(zip_path("mc_dqn"), env="mountaincar_continuous")
    with pytest.raises(KeyError, match="unknown environment"):
        from_sb3(zip_path("mc_dqn"), env="mountain_car")


def test_number_of_actions_mismatch(tmp_path):
    path = rewrite(zip_path("a2c_cartpole"), tmp_path, data=lambda d: set_n(d, 3))
    with pytest.raises(ValueError, match="3 actions != 2"):
        from_sb3(path, env="cartpole")
    with pytest.raises(SB3FormatError, match="outputs 2 values"):
        from_sb3(path)  # the network has 2 outputs: the checkpoint contradicts itself


def test_observation_bound_difference_only_warns(tmp_path, caplog):
    path = rewrite(zip_path("td3_pendulum"), tmp_path,
                   data=lambda d: set_box(d, "observation_space", "[-1. -1. -9.]", "[1. 1. 9.]"))
    with caplog.at_level(logging.WARNING, logger="torchrl_trees.oracles.sb3"):
        from_sb3(path, env="pendulum")
    assert "observation bounds differ" in caplog.text


def test_sb3_1x_spaces_are_read(tmp_path):
    # SB3 1.x (gym) writes "shape" and float32-max for unbounded; 2.x (gymnasium) "_shape".
    ckpt = read_sb3(zip_path("td3_pendulum"))
    assert ckpt.observation_shape == (3,) and ckpt.sb3_version.startswith("2.")
    np.testing.assert_array_equal(ckpt.action_low, [-2.0])
    if (PAPER_DIR / "cp_ppo.zip").is_file():
        old = read_sb3(zip_path("cp_ppo"))
        assert old.observation_shape == (4,) and old.n_actions == 2 and old.algorithm == "ppo"
        np.testing.assert_allclose(old.observation_high, [4.8, np.inf, 0.41887903, np.inf])


# ---------------------------------------------------------------- config


def test_config_group_composes():
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        cfg = compose(config_name="config",
                      overrides=["oracle=sb3", f"oracle.path={zip_path('td3_pendulum')}"])
    assert cfg.oracle.algorithm == "sb3"
    options = {k: v for k, v in cfg.oracle.items() if k not in ("algorithm", "path")}
    actor = from_sb3(cfg.oracle.path, env="pendulum", **options)
    obs, sb3_actions = recorded("td3_pendulum")
    np.testing.assert_allclose(act(actor, obs), sb3_actions, atol=1e-5)


# ---------------------------------------------------------------- helpers to edit a checkpoint


def rewrite(src: Path, tmp_path: Path, *, data=None, tensors=None, raw_data=None) -> Path:
    """Copy of SB3 zip ``src`` with its JSON ``data`` (or, ``raw_data``, its bytes) and/or ``policy.pth`` tensors edited."""
    return copy_zip(src, tmp_path / f"edited_{len(list(tmp_path.iterdir()))}.zip", data=data, tensors=tensors,
                    members=None if raw_data is None else {"data": raw_data})


def set_box(d, key, low, high):
    d[key]["low"], d[key]["high"] = low, high


def set_type(d, key, dotted):
    d[key][":type:"] = f"<class '{dotted}'>"


def set_n(d, n):
    d["action_space"]["n"] = str(n)


def set_policy_class(d, name):
    d["policy_class"]["__init__"] = f"<function {name}.__init__ at 0x0>"


def drop_activation(d):
    d["policy_kwargs"].pop("activation_fn")


def set_activation(d, text):
    d["policy_kwargs"]["activation_fn"] = text


# ---------------------------------------------------------------- VecNormalize's own pickle
NORM = DATA / "ppo_norm_pendulum.zip"  # PPO trained inside VecNormalize; its stats in ppo_norm_pendulum/


def test_vecnormalize_pickle_beside_the_zip_gives_sb3s_actions_on_raw_observations():
    # Reference: SB3's predict(VecNormalize.load(...).normalize_obs(obs)), recorded by make_sb3_fixture.py.
    obs, expected = recorded("ppo_norm_pendulum")
    actor = from_sb3(NORM, env="pendulum")  # finds ppo_norm_pendulum/vec_normalize.pkl itself
    assert actor.oracle_info["architecture"]["obs_normalization"]
    np.testing.assert_allclose(act(actor, obs), np.clip(expected, -2, 2), atol=1e-5)
    raw = act(from_sb3(NORM, env="pendulum", obs_normalization=False), obs)
    assert np.abs(raw - np.clip(expected, -2, 2)).max() > 1e-2  # without the statistics: other actions


def test_read_vecnormalize_gives_sb3s_obs_rms_bit_for_bit():
    from torchrl_trees.oracles.sb3._normalization import read_vecnormalize

    stats, rec = read_vecnormalize(DATA / "ppo_norm_pendulum" / "vec_normalize.pkl"), np.load(DATA / "ppo_norm_pendulum.npz")
    for key in ("mean", "var", "clip_obs", "epsilon"):
        np.testing.assert_array_equal(stats[key], rec[key])


def test_normalised_checkpoint_without_statistics_warns(tmp_path, caplog):
    alone = tmp_path / "agent.zip"
    alone.write_bytes(NORM.read_bytes())
    with caplog.at_level(logging.WARNING, logger="torchrl_trees.oracles.sb3"):
        from_sb3(alone, env="pendulum")
    assert "trained inside SB3's VecNormalize" in caplog.text and "vec_normalize.pkl" in caplog.text
    caplog.clear()
    (tmp_path / "vec_normalize.pkl").write_bytes((DATA / "ppo_norm_pendulum" / "vec_normalize.pkl").read_bytes())
    with caplog.at_level(logging.WARNING, logger="torchrl_trees.oracles.sb3"):
        actor = from_sb3(alone, env="pendulum")  # SB3's name, beside the zip
    assert not caplog.text and actor.oracle_info["architecture"]["obs_normalization"]


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned > /dev/null",))


@pytest.mark.parametrize("payload, reason", [
    (lambda: _Evil(), "posix.system"),
    (lambda: np.array([object()], dtype=object), "object array"),
    (lambda: {"obs_rms": None}, "no VecNormalize observation statistics"),
])
def test_hostile_vecnormalize_pickle_is_refused_without_running_it(tmp_path, payload, reason):
    import pickle

    path = tmp_path / "vec_normalize.pkl"
    path.write_bytes(pickle.dumps(payload()))
    with pytest.raises(ValueError, match=reason) as err:
        from_sb3(zip_path("td3_pendulum"), obs_normalization=path)
    assert "np.savez('obs_norm.npz'" in str(err.value)  # says how to convert it where it is trusted


def test_vecnormalize_pickle_cannot_allocate_beyond_its_bytes(tmp_path):
    # numpy.core.multiarray._reconstruct(ndarray, (10**12,), b'b') would ask for a terabyte.
    import pickletools

    from torchrl_trees.oracles.sb3._normalization import MAX_NORMALIZATION_BYTES, read_vecnormalize

    huge = (b"\x80\x04cnumpy.core.multiarray\n_reconstruct\ncnumpy\nndarray\n"
            b"\x8a\x06\x00\x10\xa5\xd4\xe8\x00\x85C\x01b\x87R.")
    (tmp_path / "huge.pkl").write_bytes(huge)
    with pytest.raises(ValueError, match="numpy's own pickling"):
        read_vecnormalize(tmp_path / "huge.pkl")
    pickletools.dis(huge, out=io.StringIO())  # a well-formed pickle: the refusal is the unpickler's
    big = tmp_path / "big.pkl"
    with big.open("wb") as f:
        f.truncate(MAX_NORMALIZATION_BYTES + 1)
    with pytest.raises(ValueError, match="MAX_NORMALIZATION_BYTES"):
        read_vecnormalize(big)


def test_frame_stacked_checkpoint_is_refused_with_a_hint():
    # td3_pendulum observes 3 values; as the checkpoint of a 1-D env it looks like 3 stacked frames
    from torchrl_trees.envs import resolve_env

    with pytest.raises(ValueError, match=r"observation shape \(3,\) != \(1,\); 3 = 3 x 1: .*VecFrameStack"):
        from_sb3(zip_path("td3_pendulum"), env=resolve_env(OneDim, max_episode_steps=10))
    with pytest.raises(ValueError, match="another environment"):
        from_sb3(zip_path("td3_pendulum"), env="acrobot")  # 3 is no multiple of 6


class OneDim(gym.Env):
    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)
    spec = None

    def reset(self, *, seed=None, options=None):
        return np.zeros(1, np.float32), {}

    def step(self, action):
        return np.zeros(1, np.float32), 0.0, False, True, {}


def test_a_users_lunarlandercontinuous_agent_acts_as_sb3_predicts():
    # scripts/train_sb3_agents.py's PPO agent (the README's own-env example), SB3's actions recorded
    obs, expected = recorded("ppo_lunarlandercontinuous")
    actor = from_sb3(DATA / "ppo_lunarlandercontinuous.zip", env="LunarLanderContinuous-v3")
    np.testing.assert_allclose(act(actor, obs), np.clip(expected, -1, 1), atol=1e-5)
    assert actor.oracle_info["architecture"]["obs_normalization"] is False
