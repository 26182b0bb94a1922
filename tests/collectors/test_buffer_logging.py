"""The dataset buffer allocates quietly: torchrl's INFO line is dropped, its warnings are not."""

import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import logging

    import torch
    from tensordict import TensorDict

    from torchrl_trees.collectors import make_dataset_buffer

    buffer = make_dataset_buffer(8)
    buffer.extend(TensorDict(observation=torch.zeros(3, 2), action=torch.zeros(3, dtype=torch.long),
                             iteration=torch.zeros(3, dtype=torch.long), batch_size=[3]))
    logging.getLogger("torchrl").warning("a real torchrl warning")
    logging.getLogger("torchrl").info("a torchrl info line of the user's own")
""")


def test_allocation_prints_nothing_but_torchrl_still_speaks():
    # a fresh interpreter: torchrl's logger writes to the process's own stdout from import on
    env = dict(os.environ, PYTHONWARNINGS="ignore", RL_LOGGING_LEVEL="INFO")
    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = proc.stdout + proc.stderr
    assert "Initialized LazyTensorStorage" not in out
    assert "a real torchrl warning" in out
    assert "a torchrl info line of the user's own" in out  # only the allocation line is dropped
