"""Fixed seeds keep giving the same trees (``tests/pinned_cases.py``, ``scripts/pin_trees.py``).

``tests/data/pinned_trees.pt`` holds ``{"cases": {name: tensors}}`` for the CPU-independent cases
and ``{"platforms": {platform_key: {name: tensors}}}`` for whole distillations, whose floats follow
the CPU (see ``pinned_cases``). ``tests/test_cpu_independence.py`` reruns this file under every
``ATEN_CPU_CAPABILITY`` the CPU offers.
"""

from pathlib import Path

import pytest
import torch
from pinned_cases import CASES, EXACT, KEYS, PER_PLATFORM, TOLERANT, platform_key

from torchrl_trees.fitting import _kernel

PINNED = torch.load(Path(__file__).with_name("data") / "pinned_trees.pt", weights_only=True)
pytestmark = pytest.mark.cpu_sensitive


def _params(tree) -> dict[str, torch.Tensor]:
    return {k: getattr(tree, k) for k in KEYS}


def test_every_case_is_pinned():
    assert set(PINNED["cases"]) == set(EXACT) | set(TOLERANT)
    assert PINNED["platforms"] and all(set(p) == set(PER_PLATFORM) for p in PINNED["platforms"].values())
    assert set(CASES) == set(EXACT) | set(TOLERANT) | set(PER_PLATFORM)


@pytest.mark.parametrize("name", sorted(EXACT))
def test_same_seed_gives_the_same_bits_on_every_cpu(name):
    if name.startswith("opct_c") and _kernel.load() is None:
        pytest.skip("no C compiler: the kernel-backed fit cannot run")
    for key, got in _params(EXACT[name]()).items():
        assert torch.equal(got, PINNED["cases"][name][key]), f"{name}.{key}"


@pytest.mark.parametrize("name", sorted(TOLERANT))
def test_same_seed_gives_the_pinned_torch_backend_tree(name):
    for key, got in _params(TOLERANT[name]()).items():
        # torch's reductions differ in the last bits between vector kernels: float32 rounding only
        torch.testing.assert_close(got, PINNED["cases"][name][key], rtol=1e-5, atol=1e-6, msg=f"{name}.{key}")


@pytest.mark.parametrize("name", sorted(PER_PLATFORM))
def test_same_seed_gives_this_platforms_pinned_distillation(name):
    key = platform_key()
    if key not in PINNED["platforms"]:
        pytest.skip(f"no pinned distillations for {key} (pinned: {', '.join(sorted(PINNED['platforms']))}); "
                    "`python scripts/pin_trees.py` adds this platform's; determinism is checked below")
    for k, got in _params(PER_PLATFORM[name]()).items():
        assert torch.equal(got, PINNED["platforms"][key][name][k]), f"{name}.{k} on {key}"


def test_a_whole_distillation_is_deterministic_on_any_platform():
    """What holds on every CPU: the same seed twice in one process gives the same bits."""
    name = "distill_mountaincar_continuous_bb_opct_d1"
    first, second = _params(PER_PLATFORM[name]()), _params(PER_PLATFORM[name]())
    assert all(torch.equal(first[k], second[k]) for k in KEYS)
