"""Progress bars show where a person watches, and stay out of log files."""

from __future__ import annotations

import sys

from torchrl_trees import distill
from torchrl_trees.collectors import IterOptions
from torchrl_trees.oracles import load_oracle

RUN = dict(depth=1, n_trees=2, sampler=IterOptions(n_base=500, n_samp=100, iterations=1), eval_episodes=2,
           test_episodes=2, final_episodes=0, evaluate_oracle=False, refine={"generations": 2, "population": 4,
                                                                           "episodes": 2, "final_episodes": 2})


def test_bars_stay_out_of_a_redirected_stderr_and_show_on_a_terminal(capsys, monkeypatch):
    oracle = load_oracle("cartpole")
    distill(oracle, "cartpole", progress=True, **RUN)  # stderr is a pipe here, as under nohup ... > log
    err = capsys.readouterr().err
    assert "\r" not in err and "it/s" not in err and "ITER OPCT" not in err
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)  # now a person watches
    distill(oracle, "cartpole", progress=True, **RUN)
    err = capsys.readouterr().err
    assert "ITER OPCT d=1 cartpole" in err and "refine cartpole d=1" in err
