"""The compiled OPCT kernel: floats independent of the CPU's instruction set, of threads and of the
caller's floating-point mode; a host-independent, concurrency-safe cache; one warning when it is
unavailable; allocation failures reported as errors; the ahead-of-time CLI."""

import concurrent.futures
import itertools
import multiprocessing
import os
import platform
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from torchrl_trees.fitting import OPCT_DEFAULTS, _kernel, fit_opct
from torchrl_trees.fitting.__main__ import main as cli_main
from torchrl_trees.native import build as native
from torchrl_trees.native.__main__ import main as native_cli_main

needs_kernel = pytest.mark.skipif(_kernel.load() is None, reason="no C compiler")
ROOT = Path(__file__).resolve().parents[2]


def level_problem(seed=0):
    """One level of many nodes of awkward sizes (1, a LANES block +- 1, large), inputs of mixed scale."""
    g = torch.Generator().manual_seed(seed)
    counts = torch.tensor([1, 2, 15, 16, 17, 63, 700, 2049])
    m, d = int(counts.sum()), 5
    x = torch.randn(m, d, generator=g) * torch.tensor([1.0, 1e3, 1e-3, 1.0, 3.0]) + 2.0
    proj = x @ torch.tensor([1.0, 1e-3, 1e3, -1.0, 0.0])
    wb = 1e-8 * torch.randn(len(counts), d + 1, generator=g)
    labels3 = (proj > 0).long() + (x[:, 3] > 2).long()
    dense = torch.stack([torch.tanh(proj), torch.sin(x[:, 0])], 1)
    return x, counts, wb, labels3, dense


def run_level(lib, x, counts, wb, labels3, dense, n_threads=1):
    """The kernel on the level for its four target paths; all outputs, concatenated."""
    g = len(counts)
    half = torch.full((g, 2), 0.5)
    p3 = torch.full((g, 3), 1 / 3)
    cases = [
        dict(labels=(labels3 > 0).long(), mean=half, std=half),  # two classes (fused)
        dict(labels=labels3, mean=p3, std=p3.sqrt()),  # three classes
        dict(ys=dense[:, :1], mean=torch.zeros(g, 1), std=torch.ones(g, 1)),  # one target (fused)
        dict(ys=dense, mean=torch.zeros(g, 2), std=torch.ones(g, 2)),  # two targets
    ]
    out = []
    for case in cases:
        res = _kernel.optimise(x, counts, wb, {**OPCT_DEFAULTS, "max_iter": 30}, lib=lib,
                               n_threads=n_threads, **case)
        out += [t.double().flatten() for t in res]
    return torch.cat(out)


# ---------------------------------------------------------------------------------- same floats
@pytest.mark.cpu_sensitive
@needs_kernel
def test_kernel_floats_do_not_depend_on_the_instruction_set(tmp_path):
    """The loaded library (AVX-512 or AVX2 clone where the CPU has them), an SSE2-only build and a build for this CPU
    (-march=native: AVX-512 where it exists) give bit-identical results. A build with FMA
    contraction (what -ffp-contract=off prevents) does not, which shows the comparison can fail."""
    problem = level_problem()
    reference = run_level(_kernel.load(), *problem)
    variants = {"sse2": ("-DOPCT_NO_CLONES",), "native": ("-DOPCT_NO_CLONES", "-march=native"),
                "avx2": ("-DOPCT_NO_CLONES", "-mavx2"),
                "fma": ("-DOPCT_NO_CLONES", "-march=native", "-ffp-contract=fast")}
    paths = {k: tmp_path / f"{k}.so" for k in variants}
    cpu_flags = Path("/proc/cpuinfo").read_text().split() if Path("/proc/cpuinfo").exists() else []
    if platform.machine() not in ("x86_64", "AMD64") or "avx2" not in cpu_flags:
        del variants["avx2"], paths["avx2"]  # an AVX2 build would not run here
    with concurrent.futures.ThreadPoolExecutor(3) as pool:
        list(pool.map(lambda k: native.compile_to(_kernel.SOURCE, native.compiler(), paths[k], native.FLAGS + variants[k]),
                      variants))
    for name in (k for k in variants if k != "fma"):
        assert torch.equal(run_level(native.open_library(_kernel.SOURCE, paths[name]), *problem), reference), name
    has_fma = "fma" in Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else False
    if has_fma and platform.machine() in ("x86_64", "AMD64"):
        assert not torch.equal(run_level(native.open_library(_kernel.SOURCE, paths["fma"]), *problem), reference)


@pytest.mark.cpu_sensitive
@needs_kernel
def test_threads_split_nodes_without_changing_a_float():
    problem = level_problem(1)
    one = run_level(_kernel.load(), *problem, n_threads=1)
    assert torch.equal(run_level(_kernel.load(), *problem, n_threads=3), one)
    g = torch.Generator().manual_seed(2)
    x = torch.randn(3000, 4, generator=g)
    y = ((x[:, 0] + x[:, 1] * x[:, 2]) > 0).long()
    a = fit_opct(x, y, depth=5, n_trees=3, seed=0, num_threads=1, kernel_threads=1)
    b = fit_opct(x, y, depth=5, n_trees=3, seed=0, num_threads=2, kernel_threads=2)
    for name in ("weight", "threshold", "leaf_value"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name


@needs_kernel
@pytest.mark.parametrize("task, n_out", [("classification", 2), ("classification", 3), ("regression", 1),
                                         ("regression", 2)])
def test_threaded_fits_are_the_sequential_fits_bit_for_bit(task, n_out, monkeypatch):
    """Every target path, several seeds and depths: 2, 3 and the automatic number of kernel threads
    (forced onto several threads for these small levels) give the one-thread trees exactly."""
    from torchrl_trees.fitting import opct

    g = torch.Generator().manual_seed(3)
    x = torch.randn(2500, 4, generator=g) * torch.tensor([1.0, 10.0, 0.1, 1.0])
    z = torch.stack([x[:, 0] + x[:, 1] / 10 * x[:, 2], torch.sin(x[:, 3]) - x[:, 0]], 1)
    y = (z[:, 0] > 0).long() + (z[:, 1] > 0.5).long() * (n_out - 2) if task == "classification" else z[:, :n_out]
    monkeypatch.setattr(opct, "ROWS_PER_KERNEL_THREAD", 1)
    monkeypatch.setattr(opct, "available_cpus", lambda: 4)
    for seed, depth in [(0, 1), (1, 3), (2, 6)]:
        one = fit_opct(x, y, depth=depth, n_trees=4, task=task, seed=seed, kernel_threads=1)
        for threads in (2, 3, None):
            got = fit_opct(x, y, depth=depth, n_trees=4, task=task, seed=seed, kernel_threads=threads)
            for name in ("weight", "threshold", "leaf_value"):
                assert torch.equal(getattr(got, name), getattr(one, name)), (seed, depth, threads, name)


def test_automatic_kernel_threads_use_the_affinity_mask_and_skip_small_levels(monkeypatch):
    from torchrl_trees.fitting import opct

    if hasattr(os, "sched_getaffinity"):
        assert opct.available_cpus() == len(os.sched_getaffinity(0))
    monkeypatch.setattr(opct, "available_cpus", lambda: 8)
    rows = opct.ROWS_PER_KERNEL_THREAD
    assert opct._kernel_threads_for(None, 100 * rows) == 8
    assert opct._kernel_threads_for(None, 3 * rows) == 3
    assert opct._kernel_threads_for(None, rows - 1) == 1
    assert opct._kernel_threads_for(5, 10) == 5
    x = torch.randn(50, 2)
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="kernel_threads must be an int >= 1 or None"):
            fit_opct(x, (x[:, 0] > 0).long(), depth=1, seed=0, kernel_threads=bad)


def test_node_chunks_cover_every_node_once_with_similar_sample_counts():
    counts = [5, 0, 300, 1, 1, 1, 90, 90, 90, 2000, 7]
    offsets = np.concatenate([[0], np.cumsum(counts)]).tolist()
    chunks = _kernel._chunks(offsets, 4)
    assert chunks[0][0] == 0 and chunks[-1][1] == len(counts)
    assert all(a[1] == b[0] for a, b in itertools.pairwise(chunks))
    assert all(b > a for a, b in chunks)
    assert len(_kernel._chunks(offsets, 100)) <= len(counts)


@needs_kernel
def test_the_callers_flush_to_zero_mode_changes_nothing_and_loading_sets_none():
    # a library built with -ffast-math switches the whole process to flush-to-zero when loaded
    assert float(torch.tensor([1e-38]) / 100) != 0.0  # subnormals survive: the kernel is loaded
    problem = level_problem(3)
    reference = run_level(_kernel.load(), *problem)
    torch.set_flush_denormal(True)
    try:
        assert torch.equal(run_level(_kernel.load(), *problem), reference)
    finally:
        torch.set_flush_denormal(False)


@needs_kernel
def test_the_kernels_sigmoid_is_accurate_to_a_few_ulps():
    lib = _kernel.load()
    p = torch.cat([torch.linspace(-90, 90, 200_001), torch.tensor([0.0, -0.0, 1e-30, -80.0, 80.0])])
    out = torch.empty_like(p)
    lib.opct_sigmoid(p.data_ptr(), out.data_ptr(), p.numel())
    ref = torch.sigmoid(p.double().clamp(-80, 80))
    rel = ((out.double() - ref) / ref).abs()
    assert float(rel.max()) < 4 * 2.0**-23, float(rel.max())


# ---------------------------------------------------------------------------------- memory
@needs_kernel
@pytest.mark.parametrize("succeed", [0, 1, 2, 3, 4, 7, 11])
def test_a_failed_allocation_is_a_memory_error_and_leaks_nothing(succeed):
    lib = _kernel.load()
    x, counts, wb, labels3, dense = level_problem()
    assert lib.opct_debug_live_allocations() == 0
    lib.opct_debug_fail_allocations_after(succeed)
    try:
        with pytest.raises(MemoryError, match="out of memory"):
            run_level(lib, x, counts, wb, labels3, dense)
    finally:
        lib.opct_debug_fail_allocations_after(-1)
    assert lib.opct_debug_live_allocations() == 0
    run_level(lib, x, counts, wb, labels3, dense)  # works again


@needs_kernel
def test_an_impossible_node_size_and_bad_widths_are_errors_not_crashes():
    lib = _kernel.load()
    one = torch.ones(1, 2)
    offsets = torch.tensor([0, 2**62])  # the buffers' size overflows: checked before any access
    wb = torch.zeros(1, 3)
    code = lib.opct_optimise(one.data_ptr(), torch.zeros(1, 2, dtype=torch.float64).data_ptr(),
                             torch.ones(1, 2, dtype=torch.float64).data_ptr(), None,
                             torch.zeros(1, dtype=torch.int64).data_ptr(), one.data_ptr(), one.data_ptr(),
                             offsets.data_ptr(), wb.data_ptr(), torch.zeros(1, dtype=torch.int64).data_ptr(),
                             1, 3, 2, 10, 0.1, 0.1, 0.01, 1e-8, 0.9, 0.999, 1, 0.0, 0.0, None)
    assert code == 1 and lib.opct_debug_live_allocations() == 0
    wide = torch.zeros(1, _kernel.MAX_WIDTH + 1)
    with pytest.raises(ValueError, match="invalid arguments"):
        _kernel.optimise(torch.zeros(4, _kernel.MAX_WIDTH), torch.tensor([4]), wide, OPCT_DEFAULTS,
                         mean=torch.zeros(1, 1), std=torch.ones(1, 1), ys=torch.zeros(4, 1), lib=lib)


def _level_in_child(queue, problem):
    queue.put(run_level(_kernel.load(), *problem, n_threads=2).tolist())


@needs_kernel
@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")
def test_a_forked_child_optimises_on_threads_of_its_own():
    problem = level_problem(3)
    parent = run_level(_kernel.load(), *problem, n_threads=2)  # the parent's pool exists now
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_level_in_child, args=(queue, problem))
    child.start()
    try:
        got = queue.get(timeout=60)  # a child reusing the parent's pool would wait forever
    finally:
        child.join(10)
        if child.is_alive():
            child.kill()
    assert got == parent.tolist()


# ---------------------------------------------------------------------------------- cache
def test_the_cache_key_ignores_the_host_name_and_follows_source_flags_and_compiler(monkeypatch, tmp_path):
    path = native.library_path(_kernel.SOURCE, "cc 1.0", cache=tmp_path)
    monkeypatch.setattr(platform, "node", lambda: "another-host")
    assert native.library_path(_kernel.SOURCE, "cc 1.0", cache=tmp_path) == path
    assert native.library_path(_kernel.SOURCE, "cc 1.1", cache=tmp_path) != path
    assert native.library_path(_kernel.SOURCE, "cc 1.0", (*native.FLAGS, "-O1"), cache=tmp_path) != path
    monkeypatch.setattr(platform, "machine", lambda: "riscv64")
    assert native.library_path(_kernel.SOURCE, "cc 1.0", cache=tmp_path) != path
    for flag in ("-march=native", "-ffast-math", "-fopenmp", "-Ofast"):
        assert flag not in native.FLAGS
    assert "-ffp-contract=off" in native.FLAGS


@pytest.fixture
def no_kernel_loaded():
    """Forget the process's loaded kernel before and after the test (the test changes the env)."""
    _kernel._loaded.cache_clear()
    yield
    _kernel._loaded.cache_clear()


@needs_kernel
def test_concurrent_first_builds_share_one_library_and_compute_nodes_without_compiler_find_it(
        monkeypatch, tmp_path, no_kernel_loaded):
    monkeypatch.setenv("TORCHRL_TREES_CACHE", str(tmp_path))
    with concurrent.futures.ThreadPoolExecutor(2) as pool:  # compiling releases the GIL
        built = list(pool.map(lambda _: native.build(_kernel.SOURCE), range(2)))
    assert built[0].path == built[1].path and built[0].path.parent == tmp_path
    assert [p.name for p in tmp_path.iterdir()] == [built[0].path.name]  # no temporary left
    assert built[0].compiler is not None
    # a node without a compiler (another host name too) loads the library the login node built
    monkeypatch.setenv("TORCHRL_TREES_CC", str(tmp_path / "no-such-cc"))
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setattr(platform, "node", lambda: "compute-node-17")
    found = native.build(_kernel.SOURCE)
    assert found.path == built[0].path and found.compiler is None and not found.built
    problem = level_problem()
    assert torch.equal(run_level(found.lib, *problem), run_level(built[0].lib, *problem))


def test_without_compiler_or_prebuilt_kernel_fit_opct_warns_once_and_uses_torch(
        monkeypatch, tmp_path, no_kernel_loaded):
    monkeypatch.setenv("TORCHRL_TREES_CACHE", str(tmp_path))
    monkeypatch.setenv("TORCHRL_TREES_CC", str(tmp_path / "no-such-cc"))
    g = torch.Generator().manual_seed(0)
    x = torch.randn(300, 3, generator=g)
    y = (x[:, 0] > 0).long()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        a = fit_opct(x, y, depth=2, seed=0)
        fit_opct(x, y, depth=2, seed=0)
    mine = [w for w in caught if "pure-torch path" in str(w.message)]
    assert len(mine) == 1 and mine[0].category is RuntimeWarning
    text = str(mine[0].message)
    for part in ("no C compiler", "apt-get install gcc", "TORCHRL_TREES_CC", "python -m torchrl_trees.native"):
        assert part in text, part
    b = fit_opct(x, y, depth=2, seed=0, backend="torch")
    assert torch.equal(a.weight, b.weight) and torch.equal(a.leaf_value, b.leaf_value)
    with pytest.raises(RuntimeError, match=r"no C compiler.*TORCHRL_TREES_CC"):
        fit_opct(x, y, depth=2, seed=0, backend="c")


def test_a_broken_compiler_is_reported_with_its_error(monkeypatch, tmp_path, no_kernel_loaded):
    fake = tmp_path / "cc"
    fake.write_text("#!/bin/sh\necho 'fake-cc 0.1'\n[ \"$1\" = --version ] || [ \"$1\" = -dumpmachine ] "
                    "|| { echo 'fatal: no space left' >&2; exit 1; }\n")
    fake.chmod(0o755)
    monkeypatch.setenv("TORCHRL_TREES_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("TORCHRL_TREES_CC", str(fake))
    with pytest.raises(native.KernelUnavailable, match="no space left"):
        native.build(_kernel.SOURCE)
    assert not any((tmp_path / "cache").iterdir())  # the failed build left no temporary file


# ---------------------------------------------------------------------------------- CLI
@needs_kernel
def test_cli_reports_the_library_and_its_self_check(capsys):
    assert cli_main([]) == 0
    out = capsys.readouterr().out
    assert str(native.cache_dir()) in out and "-ffp-contract=off" in out
    assert out.count(": ok") == 4 and "FAILED" not in out and "rollout" not in out  # the fitter's only
    assert native_cli_main([]) == 0  # both kernels
    out = capsys.readouterr().out
    assert out.count(": ok") == 5 and "FAILED" not in out  # 4 fits, and the rollout kernel's step
    assert "opct:     " in out and "rollout:  " in out and "200 of 200 next states equal gymnasium's" in out


@pytest.mark.parametrize("cli", [cli_main, native_cli_main])
def test_cli_fails_with_the_fix_when_no_kernel_can_be_had(monkeypatch, tmp_path, capsys, no_kernel_loaded, cli):
    monkeypatch.setenv("TORCHRL_TREES_CACHE", str(tmp_path))
    monkeypatch.setenv("TORCHRL_TREES_CC", str(tmp_path / "no-such-cc"))
    assert cli(["--no-check"]) == 1
    out = capsys.readouterr().out
    assert "FAILED" in out and "apt-get install gcc" in out


@needs_kernel
@pytest.mark.parametrize("package", ["fitting", "native"])
def test_python_dash_m_runs_the_cli(package):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    res = subprocess.run([sys.executable, "-m", f"torchrl_trees.{package}", "--no-check"], env=env,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "opct:" in res.stdout and "found in the cache" in res.stdout
    assert ("rollout:" in res.stdout) == (package == "native")


# A fit on data made with exact arithmetic only (PCG64 uniforms, + - *, comparisons): class
# indices (3 classes, 3 trees), two regression targets and one (the kernel's fused path).
CAPABILITY_FIT = """
import hashlib, sys
import numpy as np, torch
from torchrl_trees.fitting import fit_opct
u = np.random.Generator(np.random.PCG64(0)).random((3000, 12)).astype(np.float32)
x = torch.from_numpy(u * 4.0 - 2.0) * torch.tensor([1.0, 30.0, 0.01] * 4)
a, b = x[:, 0] - x[:, 1] / 30 + 100 * x[:, 2], x[:, 3] * x[:, 4] / 30 + x[:, 5] * 0.01
labels = (a > 0).long() + (b > 0.5).long()
trees = [fit_opct(x, labels, depth=4, n_trees=3, seed=0, backend="c"),
         fit_opct(x, torch.stack([a, a * b], 1), depth=4, task="regression", seed=1, backend="c"),
         fit_opct(x, b, depth=4, task="regression", seed=2, backend="c")]
h = hashlib.sha256()
for t in trees:
    for v in (t.weight, t.threshold, t.leaf_value):
        h.update(v.numpy().tobytes())
print(torch.backends.cpu.get_cpu_capability(), h.hexdigest(), sum(int((t.weight != 0).any(-1).sum()) for t in trees))
"""


def _capabilities() -> list[str]:
    """``default`` (torch's scalar kernels) and the vector kernels torch picks on this CPU."""
    return list(dict.fromkeys(["default", torch.backends.cpu.get_cpu_capability().lower()]))


@needs_kernel
def test_c_backend_tree_does_not_depend_on_torchs_cpu_capability():
    """The c backend grows bit-identical trees whichever vector kernels torch dispatches to: the
    initial draws and the grower's reductions do not go through them (fails with torch.randn)."""
    caps = _capabilities()
    if len(caps) < 2:
        pytest.skip(f"torch runs only {caps} on this CPU")
    procs = {cap: subprocess.Popen([sys.executable, "-c", CAPABILITY_FIT], stdout=subprocess.PIPE,
                                   stderr=subprocess.PIPE, text=True,
                                   env={**os.environ, "PYTHONPATH": str(ROOT), "ATEN_CPU_CAPABILITY": cap})
             for cap in caps}
    out = {}
    for cap, proc in procs.items():
        stdout, stderr = proc.communicate(timeout=300)
        assert proc.returncode == 0, stderr
        out[cap] = stdout.split()
    assert [o[0].lower() for o in out.values()] == caps  # each process really ran its capability
    assert all(int(o[2]) > 10 for o in out.values())  # trees with many split nodes
    assert len({o[1] for o in out.values()}) == 1, out
