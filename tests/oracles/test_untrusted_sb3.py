"""Hostile SB3 zips, ``.npz`` statistics and oracle checkpoints are refused before they allocate.

Each file is built here from a good fixture with one member, field or tensor made hostile. The
refusal must be a ``ValueError`` (``SB3FormatError`` for SB3 zips) whose message names the file,
the member or field and the limit. Bounded memory is checked by loading the large cases in a
subprocess under an address-space limit (``RLIMIT_AS``) well below what the hostile file would cost.
"""

from __future__ import annotations

import io
import json
import logging
import os
import struct
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from sb3_zips import copy_zip
from tensordict import TensorDict

from torchrl_trees.oracles import OracleNet, load_checkpoint, load_oracle, save_checkpoint
from torchrl_trees.oracles import checkpoint as checkpoint_module
from torchrl_trees.oracles.sb3 import SB3FormatError, from_sb3, read_sb3
from torchrl_trees.oracles.sb3 import _archive as archive_module
from torchrl_trees.oracles.sb3._archive import (
    MAX_DATA_BYTES,
    MAX_POLICY_BYTES,
    MAX_SPACE_DIMS,
    MAX_SPACE_ELEMENTS,
    MAX_ZIP_BYTES,
    MAX_ZIP_DIRECTORY_BYTES,
)
from torchrl_trees.oracles.sb3._normalization import MAX_NORMALIZATION_BYTES

DATA = Path(__file__).resolve().parents[1] / "data"
CARTPOLE = DATA / "a2c_cartpole.zip"  # Discrete actions, Box(4) observations
PENDULUM = DATA / "ppo_pendulum.zip"  # Box(1) actions, unsquashed (clipped) PPO means
MiB = 1 << 20
# Bombs for the memory test: far beyond the address space the subprocess is left (BOMB_MARGIN).
BOMB_BYTES = 1536 * MiB
BOMB_MARGIN = 1024 * MiB


def fixture_data(src: Path = CARTPOLE) -> dict:
    with zipfile.ZipFile(src) as z:
        return json.loads(z.read("data"))


def edited(tmp_path: Path, src: Path = CARTPOLE, *, name: str | None = None, data=None,
           tensors=None, members: dict | None = None) -> Path:
    """Copy of SB3 zip ``src``: ``data(d)`` edits the JSON, ``tensors(sd)`` returns new tensors,
    ``members`` maps a member name to its new bytes (``None`` drops it)."""
    return copy_zip(src, tmp_path / (name or f"hostile_{len(list(tmp_path.iterdir()))}.zip"), data=data,
                    tensors=tensors, members=members)


def bomb(tmp_path: Path, member: str, size: int, *, prefix: bytes = b"", fill: bytes = b"\0",
         src: Path = CARTPOLE, name: str | None = None) -> Path:
    """Copy of ``src`` whose ``member`` is ``prefix`` + ``fill`` up to ``size`` bytes, deflated.

    Streamed in 1 MiB chunks (the test itself stays small); zeros or spaces deflate about 1000:1.
    """
    dst = tmp_path / (name or f"bomb_{member}_{size}.zip")
    chunk = fill * MiB
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED,
                                                      compresslevel=1) as zout:
        for item in zin.infolist():
            if item.filename != member:
                zout.writestr(item.filename, zin.read(item.filename))
        with zout.open(member, "w", force_zip64=size >= (1 << 31) - 1) as f:
            f.write(prefix)
            left = size - len(prefix)
            while left > 0:
                f.write(chunk[:left])
                left -= len(chunk)
    return dst


def declare_size(src: Path, member: str, size: int, dst: Path) -> Path:
    """Copy of zip ``src`` whose headers claim ``member`` is ``size`` bytes uncompressed (a lie)."""
    raw = bytearray(src.read_bytes())
    with zipfile.ZipFile(src) as z:
        info, start = z.getinfo(member), z.start_dir
    assert info.file_size < (1 << 31) - 1, "no zip64 fields: the 32-bit sizes are the real ones"
    assert raw[info.header_offset:info.header_offset + 4] == b"PK\x03\x04"
    struct.pack_into("<I", raw, info.header_offset + 22, size)  # local header
    pos, name = start, member.encode()
    while raw[pos:pos + 4] == b"PK\x01\x02":  # central directory
        n, m, k = struct.unpack_from("<HHH", raw, pos + 28)
        if bytes(raw[pos + 46:pos + 46 + n]) == name:
            struct.pack_into("<I", raw, pos + 24, size)
        pos += 46 + n + m + k
    dst.write_bytes(bytes(raw))
    with zipfile.ZipFile(dst) as z:
        assert z.getinfo(member).file_size == size
    return dst


def assert_clear(err: pytest.ExceptionInfo, path: Path, *parts: str) -> None:
    """The message names the file and each of ``parts`` (field, member, limit), and no raw object."""
    message = str(err.value)
    assert isinstance(err.value, ValueError), message
    assert str(path) in message, message  # the whole path, not only its name
    for part in parts:
        assert part in message, f"{part!r} not in {message!r}"
    assert "BytesIO" not in message and " at 0x" not in message, message


# ---------------------------------------------------------------- 1. decompression bombs


def test_data_member_decompressing_past_its_limit_is_refused(tmp_path):
    # Real JSON followed by spaces: valid JSON, so the old reader decompressed and *loaded* it.
    payload = json.dumps(fixture_data()).encode()
    path = bomb(tmp_path, "data", MAX_DATA_BYTES + MiB, prefix=payload, fill=b" ")
    with pytest.raises(SB3FormatError) as err:
        read_sb3(path)
    assert_clear(err, path, "'data'", f"{MAX_DATA_BYTES:,}")


def test_policy_member_decompressing_past_its_limit_is_refused(tmp_path):
    path = bomb(tmp_path, "policy.pth", MAX_POLICY_BYTES + MiB)
    with pytest.raises(SB3FormatError) as err:
        read_sb3(path)
    assert_clear(err, path, "'policy.pth'", f"{MAX_POLICY_BYTES:,}")


@pytest.mark.parametrize("member", ["data", "policy.pth"])
def test_member_whose_header_understates_its_size_is_refused(tmp_path, member):
    # The headers claim 1 kB; the stream inflates to 8 MiB. At most the claimed size is
    # decompressed, and the checksum then fails: a clear error naming the member.
    honest = bomb(tmp_path, member, 8 * MiB, prefix=b"{}" if member == "data" else b"", fill=b" ")
    path = declare_size(honest, member, 1024, tmp_path / f"lying_{member}.zip")
    with pytest.raises(SB3FormatError) as err:
        read_sb3(path)
    assert_clear(err, path, repr(member))


def test_limits_are_module_constants_the_reader_uses(tmp_path, monkeypatch):
    # A smaller limit set on the module refuses the plain fixture: the constant is the one used.
    monkeypatch.setattr(archive_module, "MAX_POLICY_BYTES", 1000)
    with pytest.raises(SB3FormatError) as err:
        read_sb3(CARTPOLE)
    assert_clear(err, CARTPOLE, "'policy.pth'", "1,000")


def test_oversized_zip_file_is_refused_before_it_is_opened(tmp_path):
    path = tmp_path / "huge.zip"
    with open(path, "wb") as f:  # sparse: no disk used
        f.truncate(MAX_ZIP_BYTES + 1)
    with pytest.raises(SB3FormatError) as err:
        read_sb3(path)
    assert_clear(err, path, f"{MAX_ZIP_BYTES:,}")


def test_zip_directory_of_many_entries_is_refused(tmp_path):
    # zipfile builds one object per directory entry: a large directory costs memory by itself.
    names = {f"padding/{i:08d}-{'x' * 60}": b"" for i in range(MAX_ZIP_DIRECTORY_BYTES // 100)}
    path = edited(tmp_path, members=names)
    with pytest.raises(SB3FormatError) as err:
        read_sb3(path)
    assert_clear(err, path, "directory", f"{MAX_ZIP_DIRECTORY_BYTES:,}")


# ---------------------------------------------------------------- 2. shapes and JSON structure


def set_shape(space: str, shape):
    def edit(d):
        d[space]["_shape"] = shape
    return edit


@pytest.mark.parametrize(
    ("shape", "message"),
    [
        ([-4], "not positive"),
        ([0], "not positive"),
        (["x"], "not an integer"),
        (["4"], "not an integer"),
        ([2.5], "not an integer"),
        ([True], "not an integer"),
        ([[4]], "not an integer"),
        ("[4]", "list of dimensions"),
        (None, "list of dimensions"),
        ([1] * (MAX_SPACE_DIMS + 1), f"more than the {MAX_SPACE_DIMS}"),
        ([MAX_SPACE_ELEMENTS + 1], f"{MAX_SPACE_ELEMENTS:,}"),
        ([1000, 1001], f"{MAX_SPACE_ELEMENTS:,}"),
        ([10**400], f"{MAX_SPACE_ELEMENTS:,}"),
    ],
)
def test_unreadable_or_oversized_observation_shapes_are_refused(tmp_path, shape, message):
    path = edited(tmp_path, data=set_shape("observation_space", shape))
    with pytest.raises(SB3FormatError) as err:
        read_sb3(path)
    assert_clear(err, path, "observation_space", message)


@pytest.mark.parametrize("shape", [[-1], [300_000_000], ["x"]])
def test_unreadable_or_oversized_action_shapes_are_refused(tmp_path, shape):
    path = edited(tmp_path, PENDULUM, data=set_shape("action_space", shape))
    with pytest.raises(SB3FormatError) as err:
        read_sb3(path)
    assert_clear(err, path, "action_space")


@pytest.mark.parametrize(("n", "message"), [("0", "not between 1"), ("-3", "not between 1"),
                                             (str(10**12), "MAX_DISCRETE_ACTIONS"),
                                             ("2.5", "cannot read"), ([2], "cannot read")])
def test_unreadable_or_oversized_discrete_n_is_refused(tmp_path, n, message):
    def edit(d):
        d["action_space"]["n"] = n
    path = edited(tmp_path, data=edit)
    with pytest.raises(SB3FormatError) as err:
        read_sb3(path)
    assert_clear(err, path, message)


@pytest.mark.parametrize(
    ("raw", "message"),
    [
        (b"[" * 100_000 + b"]" * 100_000, "nests deeper"),
        (b'{"a": ' * 50_000 + b"1" + b"}" * 50_000, "nests deeper"),
        (b'{"n": ' + b"9" * 5000 + b"}", "not JSON"),  # Python refuses ints of > 4300 digits
        (b"\xff\xfe not utf-8", "not JSON"),
    ],
)
def test_deeply_nested_or_malformed_data_json_is_refused(tmp_path, raw, message):
    path = edited(tmp_path, members={"data": raw})
    with pytest.raises(SB3FormatError) as err:
        read_sb3(path)
    assert_clear(err, path, "'data'", message)


@pytest.mark.parametrize(("low", "high", "named"), [("[nan]", "[2.]", "action_space.low"),  # NaN bound
                                                    ("[2.]", "[-2.]", "low > high")])  # reversed
def test_nan_or_reversed_action_bounds_are_refused(tmp_path, low, high, named):
    def edit(d):
        d["action_space"]["low"], d["action_space"]["high"] = low, high
    path = edited(tmp_path, PENDULUM, data=edit)
    with pytest.raises(SB3FormatError) as err:
        read_sb3(path)
    assert_clear(err, path, named)


def test_oversized_bound_text_is_not_tokenised(tmp_path, caplog):
    # An observation bound of 2 MB text for a 4-element space is unreadable (treated as
    # unbounded, with a warning), not split into a million tokens.
    def edit(d):
        d["observation_space"]["low"] = "[" + "0 " * 1_000_000 + "]"
    with caplog.at_level(logging.WARNING, logger="torchrl_trees.oracles.sb3"):
        ckpt = read_sb3(edited(tmp_path, data=edit))
    assert np.isneginf(ckpt.observation_low).all()
    assert "observation_space.low unreadable" in caplog.text


# ---------------------------------------------------------------- 3. non-finite weights


@pytest.mark.parametrize("value", [float("nan"), float("inf"), float("-inf")])
def test_sb3_policy_with_non_finite_weights_is_refused(tmp_path, value):
    def poison(sd):
        sd["action_net.weight"][0, 1] = value
        return sd
    path = edited(tmp_path, tensors=poison)
    with pytest.raises(SB3FormatError) as err:
        from_sb3(path, env="cartpole")
    assert_clear(err, path, "'action_net.weight'", "non-finite", "policy.pth")


def test_wrongly_shaped_bias_is_refused(tmp_path):
    # A bias of one element would broadcast silently into every unit of the layer.
    def edit(sd):
        sd["action_net.bias"] = sd["action_net.bias"][:1]
        return sd
    path = edited(tmp_path, tensors=edit)
    with pytest.raises(SB3FormatError) as err:
        from_sb3(path)
    assert_clear(err, path, "action_net.bias")


def _net():
    torch.manual_seed(0)
    return OracleNet(4, 2, hidden=(8,))


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_oracle_checkpoint_with_non_finite_weights_is_refused(tmp_path, value):
    net = _net()
    with torch.no_grad():
        net.mlp[0].weight[3, 2] = value
    path = save_checkpoint(tmp_path / "c.pt", net, env="cartpole", algorithm="ppo", metadata={})
    with pytest.raises(ValueError) as err:
        load_oracle(path)
    assert_clear(err, path, "'mlp.0.weight'", "non-finite")


def test_oversized_oracle_checkpoint_is_refused(tmp_path):
    path = tmp_path / "huge.pt"
    with open(path, "wb") as f:
        f.truncate(checkpoint_module.MAX_CHECKPOINT_BYTES + 1)
    with pytest.raises(ValueError) as err:
        load_checkpoint(path)
    assert_clear(err, path, f"{checkpoint_module.MAX_CHECKPOINT_BYTES:,}")


@pytest.mark.parametrize(("hidden", "message"), [([1_000_000], "declares 7,000,002 weights"),
                                                 ([8, -1], "positive layer widths"),
                                                 ([8.5], "positive layer widths"),
                                                 ([1] * 65, "MAX_HIDDEN_LAYERS")])
def test_oracle_architecture_larger_than_its_weights_is_refused_before_building(tmp_path, hidden,
                                                                                 message):
    path = save_checkpoint(tmp_path / "c.pt", _net(), env="cartpole", algorithm="ppo", metadata={})
    ckpt = torch.load(path, weights_only=True)
    ckpt["architecture"]["hidden"] = hidden
    torch.save(ckpt, path)
    with pytest.raises(ValueError) as err:
        load_oracle(path)
    assert_clear(err, path, message)


# ---------------------------------------------------------------- 4. names in messages


def test_policy_pth_errors_name_the_zip_and_the_member(tmp_path):
    path = edited(tmp_path, name="my_model.zip", members={"policy.pth": b"not a torch file"})
    with pytest.raises(SB3FormatError) as err:
        read_sb3(path)
    assert_clear(err, path, "'policy.pth'", "not a torch.save file")
    assert "<" not in str(err.value)  # no "<BytesIO>" or "<_io.BytesIO object at 0x...>"


def test_stride_zero_tensor_in_policy_pth_is_refused(tmp_path):
    # 4 bytes of storage declaring 10**7 elements: refused, never materialised.
    path = edited(tmp_path, tensors=lambda sd: {**sd, "big": torch.zeros(1).expand(10**7)})
    with pytest.raises(SB3FormatError) as err:
        read_sb3(path)
    assert_clear(err, path, "'policy.pth'", "big", "broadcast")


# ---------------------------------------------------------------- 5. .npz normalisation statistics


def npz(path: Path, **arrays) -> Path:
    np.savez(path, **arrays)
    return path


def test_good_npz_still_loads(tmp_path):
    stats = npz(tmp_path / "ok.npz", mean=np.zeros(4), var=np.ones(4, dtype=np.float32),
                clip_obs=np.float64(5.0), epsilon=1e-8)
    actor = from_sb3(CARTPOLE, env="cartpole", obs_normalization=stats)
    actor(TensorDict(observation=torch.zeros(3, 4), batch_size=[3]))
    assert actor.module[0].normalization.clip_obs == 5.0


@pytest.mark.parametrize(
    ("arrays", "message"),
    [
        (dict(mean=[0, np.nan, 0, 0], var=np.ones(4)), "mean holds 1 non-finite"),
        (dict(mean=np.zeros(4), var=[1, 1, np.inf, 1]), "var holds 1 non-finite"),
        (dict(mean=np.zeros(4), var=np.ones(4), epsilon=np.inf), "epsilon >= 0"),
        (dict(mean=np.zeros(4), var=np.ones(4), clip_obs=np.nan), "clip_obs > 0"),
        (dict(mean=np.zeros(4), var=np.ones(4), clip_obs=[1.0, 2.0]), "clip_obs must be one number"),
        (dict(mean=np.zeros(4), var=np.ones(4), extra=1), "unknown entries ['extra']"),
        (dict(mean=np.array(["a"] * 4), var=np.ones(4)), "normalisation statistics are numbers"),
        (dict(mean=np.zeros(MAX_SPACE_ELEMENTS + 1, dtype=np.int8), var=np.ones(4)),
         f"{MAX_SPACE_ELEMENTS:,}"),
    ],
)
def test_hostile_npz_statistics_are_refused(tmp_path, arrays, message):
    path = npz(tmp_path / "stats.npz", **arrays)
    with pytest.raises(ValueError) as err:
        from_sb3(CARTPOLE, obs_normalization=path)
    assert_clear(err, path, message)


def npy_header(shape, dtype="<f8") -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": dtype, "fortran_order": False, "shape": shape})
    return buf.getvalue()


def test_npz_array_declaring_a_huge_shape_is_refused_before_allocating(tmp_path):
    path = tmp_path / "stats.npz"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("mean.npy", npy_header((10**10,)) + bytes(32))  # 80 GB declared, 32 B stored
        z.writestr("var.npy", npy_header((4,)) + bytes(32))
    with pytest.raises(ValueError) as err:
        from_sb3(CARTPOLE, obs_normalization=path)
    assert_clear(err, path, "'mean.npy'", f"{MAX_SPACE_ELEMENTS:,}")


def test_truncated_npz_array_is_refused(tmp_path):
    path = tmp_path / "stats.npz"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("mean.npy", npy_header((4,)) + bytes(8))
        z.writestr("var.npy", npy_header((4,)) + bytes(32))
    with pytest.raises(ValueError) as err:
        from_sb3(CARTPOLE, obs_normalization=path)
    assert_clear(err, path, "'mean.npy'", "truncated")


def test_npz_bomb_and_oversized_npz_are_refused(tmp_path):
    path = tmp_path / "bomb.npz"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        with z.open("mean.npy", "w") as f:
            f.write(npy_header((MAX_NORMALIZATION_BYTES // 8 + MiB,)))
            for _ in range(MAX_NORMALIZATION_BYTES // MiB + 8):
                f.write(bytes(MiB))
        z.writestr("var.npy", npy_header((4,)) + bytes(32))
    with pytest.raises(ValueError) as err:
        from_sb3(CARTPOLE, obs_normalization=path)
    assert_clear(err, path, "mean.npy", f"{MAX_NORMALIZATION_BYTES:,}")
    big = tmp_path / "big.npz"
    with open(big, "wb") as f:
        f.truncate(MAX_NORMALIZATION_BYTES + 1)
    with pytest.raises(ValueError) as err:
        from_sb3(CARTPOLE, obs_normalization=big)
    assert_clear(err, big, f"{MAX_NORMALIZATION_BYTES:,}")


# ---------------------------------------------------------------- bounded memory (subprocess)

PROBE = textwrap.dedent(
    """
    import json, resource, sys
    import torch
    torch.set_num_threads(1)
    from torchrl_trees.oracles import load_oracle
    from torchrl_trees.oracles.sb3 import from_sb3

    def load(job):
        if job["loader"] == "oracle":
            return load_oracle(job["path"])
        return from_sb3(job["path"], obs_normalization=job.get("npz"))

    jobs = json.loads(sys.argv[1])
    load({"loader": "sb3", "path": sys.argv[2]})  # a good file: everything imported and warm
    status = dict(line.split(":", 1) for line in open("/proc/self/status"))
    size = int(status["VmSize"].split()[0]) * 1024
    margin = int(sys.argv[3])
    resource.setrlimit(resource.RLIMIT_AS, (size + margin, resource.getrlimit(resource.RLIMIT_AS)[1]))
    out = []
    for job in jobs:
        try:
            load(job)
            out.append({"outcome": "loaded"})
        except BaseException as err:
            out.append({"outcome": type(err).__name__, "value_error": isinstance(err, ValueError),
                        "message": str(err)[:2000]})
    print("RESULTS " + json.dumps(out))
    """
)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_AS and /proc are Linux's")
def test_hostile_files_are_refused_within_bounded_memory(tmp_path):
    """Each file would cost gigabytes; the loader gets 1 GiB of address space above its baseline."""
    payload = json.dumps(fixture_data()).encode()
    data_bomb = bomb(tmp_path, "data", BOMB_BYTES, prefix=payload, fill=b" ", name="data_bomb.zip")
    policy_bomb = bomb(tmp_path, "policy.pth", BOMB_BYTES, name="policy_bomb.zip")
    lying = declare_size(data_bomb, "data", len(payload), tmp_path / "data_lying.zip")
    wide = edited(tmp_path, name="wide.zip", data=set_shape("observation_space", [300_000_000]))
    square = edited(tmp_path, name="square.zip", data=set_shape("observation_space", [100_000, 100_000]))
    huge_npz = tmp_path / "huge.npz"
    with zipfile.ZipFile(huge_npz, "w") as z:
        z.writestr("mean.npy", npy_header((10**10,)) + bytes(32))
        z.writestr("var.npy", npy_header((4,)) + bytes(32))
    oracle = save_checkpoint(tmp_path / "wide_oracle.pt", _net(), env="cartpole", algorithm="ppo",
                             metadata={})
    ckpt = torch.load(oracle, weights_only=True)
    ckpt["architecture"]["hidden"] = [10**9]  # 16 GB of float32 for a 4 -> 10**9 -> 2 network
    torch.save(ckpt, oracle)
    jobs = {
        data_bomb: ("'data'", f"{MAX_DATA_BYTES:,}"),
        policy_bomb: ("'policy.pth'", f"{MAX_POLICY_BYTES:,}"),
        lying: ("'data'", "Bad CRC-32"),
        wide: ("observation_space", f"{MAX_SPACE_ELEMENTS:,}"),
        square: ("observation_space", f"{MAX_SPACE_ELEMENTS:,}"),
        huge_npz: ("'mean.npy'", f"{MAX_SPACE_ELEMENTS:,}"),
        oracle: ("weights do not match", "declares"),
    }
    spec = [{"loader": "oracle" if p == oracle else "sb3", "path": str(CARTPOLE if p == huge_npz else p),
             "npz": str(p) if p == huge_npz else None} for p in jobs]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "MALLOC_ARENA_MAX": "2"}
    run = subprocess.run([sys.executable, "-c", PROBE, json.dumps(spec), str(CARTPOLE), str(BOMB_MARGIN)],
                         capture_output=True, text=True, timeout=300, env=env)
    lines = [line for line in run.stdout.splitlines() if line.startswith("RESULTS ")]
    assert run.returncode == 0 and lines, f"rc={run.returncode}\n{run.stdout[-3000:]}\n{run.stderr[-3000:]}"
    results = json.loads(lines[0][len("RESULTS "):])
    for (path, parts), result in zip(jobs.items(), results, strict=True):
        assert result["outcome"] in ("SB3FormatError", "ValueError", "UntrustedInputError"), (path.name, result)
        assert result["value_error"], (path.name, result)
        for part in (path.name, *parts):
            assert part in result["message"], (path.name, part, result["message"])
