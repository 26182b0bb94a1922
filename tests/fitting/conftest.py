"""The fitters run many small kernels; on this shared 2-core machine intra-op threads only add
spin-waiting (a depth-4 fit takes ~10x longer with 2 threads under load), so these tests use one."""

import pytest
import torch


@pytest.fixture(autouse=True)
def _one_torch_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
