"""CI runs on one CPU; users run on others. This reruns every test marked ``cpu_sensitive`` (pinned
trees, bit-exact kernels, fused rollouts against gymnasium, pinned oracle trainings) in
subprocesses as other CPUs would run them: under each ``ATEN_CPU_CAPABILITY`` torch offers here
(``default`` = an SSE2-only CPU's kernels, ``avx2``, ``avx512``) and with the OPCT kernel forced
onto each instruction-set variant this CPU can execute (``TORCHRL_TREES_KERNEL_ISA``). A test that
compares with a reference only exact on the CI machine's CPU fails here, not on a user's machine.
"""

from __future__ import annotations

import concurrent.futures
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_trees.fitting import _kernel

ROOT = Path(__file__).resolve().parents[1]
CPU_FLAGS = set(Path("/proc/cpuinfo").read_text().split()) if Path("/proc/cpuinfo").exists() else set()
X86 = platform.machine() in ("x86_64", "AMD64")


def capabilities() -> list[str]:
    """The values of ``ATEN_CPU_CAPABILITY`` torch can run here, scalar first."""
    best = torch.backends.cpu.get_cpu_capability().lower()
    ladder = ["default", "avx2", "avx512"] if X86 else ["default", best]
    return ladder[: ladder.index(best) + 1] if best in ladder else ["default", best]


def kernel_isas() -> list[str]:
    """The OPCT kernel variants this CPU executes (``auto`` picks the last one)."""
    if not X86:
        return ["auto"]
    return ["sse2"] + ["avx2"] * ("avx2" in CPU_FLAGS) + ["avx512"] * ("avx512f" in CPU_FLAGS)


def _sensitive_files() -> list[str]:
    here = Path(__file__).resolve()
    return sorted(str(p.relative_to(ROOT)) for p in (ROOT / "tests").rglob("test_*.py")
                  if p != here and "pytest.mark.cpu_sensitive" in p.read_text())


def _runs() -> list[dict[str, str]]:
    caps, isas = capabilities(), kernel_isas()
    runs = [{"ATEN_CPU_CAPABILITY": cap} for cap in caps[:-1]]  # the last is what the suite itself runs
    runs += [{"TORCHRL_TREES_KERNEL_ISA": isa} for isa in isas[:-1]]  # likewise: auto = the best one
    return runs


@pytest.mark.cpu_sensitive
def test_the_requested_instruction_sets_are_in_effect():
    """Inside each rerun: torch and the kernel really run what the environment asks for."""
    cap = os.environ.get("ATEN_CPU_CAPABILITY")
    if cap:
        assert torch.backends.cpu.get_cpu_capability().lower() == cap.lower()
    isa = os.environ.get("TORCHRL_TREES_KERNEL_ISA", "auto")
    if isa != "auto" and _kernel.load() is not None:
        assert _kernel.isa() == isa


def test_cpu_sensitive_tests_pass_under_every_capability_and_kernel_isa():
    runs = _runs()
    if not runs:
        pytest.skip("this CPU offers one instruction set only; nothing else to emulate")
    files = _sensitive_files()
    assert len(files) >= 5, files  # the marked tests were found

    def run(extra: dict[str, str]):
        env = {**os.environ, "PYTHONPATH": str(ROOT), **extra}
        cmd = [sys.executable, "-m", "pytest", "-q", "-x", "-m", "cpu_sensitive", "-p", "no:cacheprovider",
               "--no-header", *files, str(Path(__file__).relative_to(ROOT))]
        return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)

    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        results = list(pool.map(run, runs))
    failures = {str(extra): r.stdout[-3000:] + r.stderr[-2000:] for extra, r in zip(runs, results, strict=True)
                if r.returncode != 0}
    assert not failures, failures
    for r in results:  # each rerun really ran tests
        assert " passed" in r.stdout.splitlines()[-1], r.stdout[-500:]
