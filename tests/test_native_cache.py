"""The compiled-library cache (``torchrl_trees/native/build.py``) loads only verified libraries that
nobody else could have replaced: a truncated or overwritten library is rebuilt (or, without a
compiler, refused with a warning naming it), never loaded; a cache that others can write is not
used. Every load runs in a subprocess: loading a damaged library can kill the process (SIGBUS)."""

import hashlib
import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from torchrl_trees.native import build as _native

ROOT = Path(__file__).resolve().parents[1]
OTHER_UID = 12345  # a user who is not us (and not root)
needs_compiler = pytest.mark.skipif(_native.compiler() is None, reason="no C compiler")
needs_root = pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() != 0,
                                reason="giving files to another user needs root")

# Loads the OPCT kernel as fit_opct does, fits a small tree with it and with the pure-torch path,
# and prints what happened as JSON.
SCRIPT = textwrap.dedent("""
    import hashlib, json, os, warnings
    import torch
    torch.set_num_threads(1)
    os.umask(int(os.environ.get("TEST_UMASK", "0o22"), 8))
    from torchrl_trees.fitting import _kernel, fit_opct
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        kernel = _kernel._loaded()[0]
        g = torch.Generator().manual_seed(0)
        x = torch.randn(400, 3, generator=g)
        y = ((x[:, 0] + 0.5 * x[:, 1]) > 0).long()
        fit = fit_opct(x, y, depth=3, seed=0, kernel_threads=1)
        ref = fit_opct(x, y, depth=3, seed=0, backend="torch")
    leaves = [t.leaf_index(x[None]) for t in (fit, ref)]
    maps = open("/proc/self/maps").read() if os.path.exists("/proc/self/maps") else ""
    print(json.dumps({
        "loaded": kernel is not None,
        "path": None if kernel is None else str(kernel.path),
        "built": None if kernel is None else kernel.built,
        "agree": float((leaves[0] == leaves[1]).double().mean()),
        "weights": hashlib.sha256(fit.weight.numpy().tobytes()).hexdigest(),
        "torch_weights": hashlib.sha256(ref.weight.numpy().tobytes()).hexdigest(),
        "warnings": [str(w.message) for w in caught],
        "maps": maps,
    }))
""")

# A library that says it is the OPCT kernel and, when it is loaded, leaves a mark.
PLANTED = textwrap.dedent("""
    #include <stdio.h>
    __attribute__((constructor)) static void mark(void) {
        FILE *f = fopen(MARK, "w");
        if (f) fclose(f);
    }
    int opct_abi_version(void) { return 6; }
""")


def run(cache: Path, tmp: Path, cc: str | None = "default", umask: int = 0o022) -> tuple[int, dict | str]:
    """SCRIPT in a fresh interpreter with this cache (and compiler: None for none); (rc, its report)."""
    env = {k: v for k, v in os.environ.items() if k not in ("CC", "TORCHRL_TREES_CC")}
    env.update(PYTHONPATH=str(ROOT), TORCHRL_TREES_CACHE=str(cache), TMPDIR=str(tmp / "tmpdir"),
               TEST_UMASK=oct(umask))
    (tmp / "tmpdir").mkdir(exist_ok=True)
    if cc is None:
        env["TORCHRL_TREES_CC"] = str(tmp / "no-such-cc")
    elif cc != "default":
        env["TORCHRL_TREES_CC"] = cc
    res = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600)
    if res.returncode != 0:
        return res.returncode, res.stderr[-3000:]
    return 0, json.loads(res.stdout.strip().splitlines()[-1])


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    """A freshly built library (its name in a cache, its bytes) and the report of a run that loads it."""
    if _native.compiler() is None:
        pytest.skip("no C compiler")
    base = tmp_path_factory.mktemp("pristine")
    rc, report = run(base / "cache", base)
    assert rc == 0, report
    assert report["loaded"] and report["built"] and report["agree"] >= 0.99, report
    path = Path(report["path"])
    assert path.parent == base / "cache" and _native.library_problem(path) is None
    return path.name, path.read_bytes(), report


def cache_with(tmp_path, pristine) -> Path:
    """A cache holding a copy of the pristine library; the copy's path."""
    name, data, _ = pristine
    (tmp_path / "cache").mkdir()
    path = tmp_path / "cache" / name
    path.write_bytes(data)
    path.chmod(0o755)
    return path


def assert_works_and_rebuilt(rc, report, path, pristine):
    assert rc == 0, f"the process died (rc {rc}): {report}"
    assert report["loaded"] and report["built"] and report["path"] == str(path), report
    assert report["weights"] == pristine[2]["weights"] and report["agree"] >= 0.99
    assert path.read_bytes() == pristine[1]  # rebuilt: size and hash back
    assert not any(p.name.endswith(".tmp") for p in path.parent.iterdir())
    assert not [w for w in report["warnings"] if "pure-torch" in w or "install a C compiler" in w], report


# ---------------------------------------------------------------------------------- damaged files
@needs_compiler
def test_a_truncated_library_is_rebuilt_not_loaded(tmp_path, pristine):
    """A partial copy used to kill every process that loaded it with SIGBUS (rc 135)."""
    path = cache_with(tmp_path, pristine)
    os.truncate(path, len(pristine[1]) // 2)
    assert_works_and_rebuilt(*run(path.parent, tmp_path), path, pristine)


@needs_compiler
@pytest.mark.parametrize("sealed", [False, True], ids=["garbage", "garbage-with-a-valid-checksum"])
def test_an_overwritten_library_is_rebuilt_without_telling_to_install_a_compiler(tmp_path, pristine, sealed):
    """Garbage used to stay in the cache for good (every run on the slow path, told to install a
    compiler). Garbage with a matching checksum record passes the check but fails to load: it is
    rebuilt once too."""
    path = cache_with(tmp_path, pristine)
    path.write_bytes(os.urandom(len(pristine[1]) // 3))
    if sealed:
        _native.seal(path)
        assert _native.library_problem(path) is None
    assert_works_and_rebuilt(*run(path.parent, tmp_path), path, pristine)


@pytest.mark.parametrize("damage", ["truncated", "garbage", "unsealed"])
def test_without_a_compiler_a_damaged_library_is_named_and_torch_runs(tmp_path, pristine, damage):
    """No compiler to rebuild it: a warning names the damaged file, the fit runs on torch, the
    file is never loaded (a truncated one used to kill the process)."""
    path = cache_with(tmp_path, pristine)
    if damage == "truncated":
        os.truncate(path, len(pristine[1]) // 2)
    elif damage == "garbage":
        path.write_bytes(os.urandom(5000))
    else:  # a whole library without its checksum record, as an older torchrl_trees built it
        path.write_bytes(pristine[1][:-_native._SEAL.size])
    before = path.read_bytes()
    rc, report = run(path.parent, tmp_path, cc=None)
    assert rc == 0, f"the process died (rc {rc}): {report}"
    assert not report["loaded"] and str(path) not in report["maps"]
    assert report["weights"] == report["torch_weights"] and report["agree"] == 1.0
    (warning,) = [w for w in report["warnings"] if "pure-torch" in w]
    assert f"{path} is damaged" in warning and "no C compiler" in warning, warning
    assert "python -m torchrl_trees.native --force" in warning
    assert path.read_bytes() == before  # left for a machine with a compiler to replace


@needs_compiler
def test_processes_repairing_the_same_library_at_once_both_get_a_whole_one(tmp_path, pristine):
    path = cache_with(tmp_path, pristine)
    os.truncate(path, 1000)
    env = {k: v for k, v in os.environ.items() if k not in ("CC", "TORCHRL_TREES_CC")}
    env.update(PYTHONPATH=str(ROOT), TORCHRL_TREES_CACHE=str(path.parent))
    code = ("from torchrl_trees.fitting import _kernel; from torchrl_trees.native import build; "
            "k = build.build(_kernel.SOURCE); print(k.built, k.lib.opct_abi_version())")
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    assert all(out.split()[-1] == "6" for out, _ in outs)
    assert path.read_bytes() == pristine[1] and [p.name for p in path.parent.iterdir()] == [path.name]


# ---------------------------------------------------------------------------------- who may write
def plant(path: Path, tmp_path: Path) -> Path:
    """A sealed library at ``path`` that leaves a mark when loaded; the mark's path."""
    mark = tmp_path / "LOADED"
    src = tmp_path / "planted.c"
    src.write_text(f'#define MARK "{mark}"\n' + PLANTED)
    subprocess.run([_native.compiler(), "-shared", "-fPIC", str(src), "-o", str(path)], check=True)
    _native.seal(path)  # its checksum is right: only the ownership check keeps it out
    return mark


@needs_compiler
@needs_root
@pytest.mark.parametrize("owner, mode", [(OTHER_UID, 0o777), ("me", 0o777), ("me", 0o775)],
                         ids=["others-dir", "my-dir-world-writable", "my-dir-group-writable"])
@pytest.mark.parametrize("with_cc", [True, False], ids=["cc", "no-cc"])
def test_a_cache_others_can_write_is_not_loaded_from(tmp_path, pristine, owner, mode, with_cc):
    """A library in a directory someone else can write is never loaded, whatever its checksum;
    the warning names the directory and the fix. With a compiler the kernel is built in the
    private per-user cache, without one the fit runs on torch."""
    cache = tmp_path / "shared"
    cache.mkdir()
    path = cache / pristine[0]
    mark = plant(path, tmp_path)
    if owner != "me":
        os.chown(path, owner, owner)
        os.chown(cache, owner, owner)
    else:  # a group that is not our private one
        os.chown(cache, -1, OTHER_UID)
    path.chmod(0o755)
    cache.chmod(mode)
    rc, report = run(cache, tmp_path, cc="default" if with_cc else None)
    assert rc == 0, report
    assert not mark.exists(), "the planted library was loaded"
    assert str(path) not in report["maps"]
    (warning,) = [w for w in report["warnings"] if "does not load compiled libraries" in w]
    assert f"from the cache {cache}: {cache} is" in warning and "TORCHRL_TREES_CACHE" in warning
    assert f"chmod go-w {cache}" in warning
    assert ("owned by uid 12345" in warning) == (owner != "me")
    private = tmp_path / "tmpdir" / f"torchrl_trees-{os.geteuid()}"
    assert str(private) in warning
    if with_cc:
        assert report["loaded"] and Path(report["path"]).parent == private, report
        assert report["weights"] == pristine[2]["weights"]
        assert private.stat().st_mode & 0o777 == 0o700
    else:
        assert not report["loaded"] and report["weights"] == report["torch_weights"]


@needs_compiler
@needs_root
@pytest.mark.parametrize("where", ["my-dir", "sticky-dir"])
def test_a_library_owned_by_someone_else_is_replaced_not_loaded(tmp_path, pristine, where):
    """In a directory of ours, or a sticky world-writable one like /tmp (where only a file's owner
    can replace it), a library another user owns or can write is rebuilt, never loaded."""
    cache = tmp_path / "cache"
    cache.mkdir(mode=0o755)
    if where == "sticky-dir":
        cache.chmod(0o1777)
    path = cache / pristine[0]
    mark = plant(path, tmp_path)
    os.chown(path, OTHER_UID, OTHER_UID)
    path.chmod(0o777)
    assert "owned by uid 12345" in _native.library_problem(path)
    rc, report = run(cache, tmp_path)
    assert rc == 0, report
    assert not mark.exists(), "the planted library was loaded"
    assert report["loaded"] and report["built"] and report["path"] == str(path)
    assert path.stat().st_uid == os.geteuid() and path.read_bytes() == pristine[1]
    assert not [w for w in report["warnings"] if "does not load" in w or "pure-torch" in w]


@needs_compiler
def test_a_sticky_cache_with_my_own_library_is_used(tmp_path, pristine):
    path = cache_with(tmp_path, pristine)
    path.parent.chmod(0o1777)
    rc, report = run(path.parent, tmp_path)
    assert rc == 0, report
    assert report["loaded"] and not report["built"] and report["path"] == str(path)
    assert report["warnings"] == []


def test_a_writable_directory_above_the_cache_is_named(tmp_path):
    """Whoever can write a directory above the cache can swap the cache itself."""
    (tmp_path / "open").mkdir()
    (tmp_path / "open").chmod(0o777)
    (tmp_path / "open" / "mine").mkdir(mode=0o755)
    d, why = _native.unsafe_directory(tmp_path / "open" / "mine" / "not-yet-there")
    assert d == tmp_path / "open" and "writable by others (mode 777)" in why
    (tmp_path / "open").chmod(0o1777)  # sticky: only the owner can rename "mine"
    assert _native.unsafe_directory(tmp_path / "open" / "mine" / "not-yet-there") is None
    assert _native.unsafe_directory(tmp_path) is None


@needs_compiler
def test_a_permissive_umask_still_makes_a_cache_only_i_can_write(tmp_path, pristine):
    """With umask 002 (usual with per-user groups) the cache and its libraries are made 0755,
    so the next process trusts them."""
    cache = tmp_path / "new" / "cache"
    rc, report = run(cache, tmp_path, umask=0o002)
    assert rc == 0 and report["loaded"] and report["built"] and report["warnings"] == [], report
    for p in (cache.parent, cache, Path(report["path"])):
        assert p.stat().st_mode & 0o777 == 0o755, p
    rc, report = run(cache, tmp_path, umask=0o002)
    assert rc == 0 and report["loaded"] and not report["built"] and report["warnings"] == [], report
    shutil.rmtree(cache.parent)
