"""benchmarks/iteration.py: the spyct reference is measured in the run or says "not measured", never quoted.

None of these needs spyct; the one that runs spyct's loop skips where ``build_spyct.py`` has not built it.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"
if str(BENCHMARKS) not in sys.path:  # the script imports its siblings, as `python benchmarks/...` does
    sys.path.insert(0, str(BENCHMARKS))

import iteration  # noqa: E402
from reference import paper_loop  # noqa: E402
from reference.paper_loop import PaperRun, Round  # noqa: E402

OURS = {"fit": 0.05, "eval": 0.01, "label": 0.002, "it": 0.062, "run": 1.0, "sel": -105.0}


def paper_run() -> PaperRun:
    rounds = [Round(fit_time=0.5, eval_time=e, label_time=lt, env_steps=1000, mean_return=-120.0, best_return=-110.0)
              for e, lt in ((2.0, 0.01), (3.0, 0.03), (4.0, 0.0))]
    return PaperRun(sampling_time=5.0, sampling_steps=20_000, rounds=rounds, best_return=-110.0)


def test_no_quoted_spyct_figures():
    source = (BENCHMARKS / "iteration.py").read_text()
    assert "SPYCT_MS" not in source and "opct_fit" not in source
    assert not hasattr(iteration, "spyct_seconds")


def test_row_without_spyct_says_not_measured():
    row = iteration.format_row("mountaincar", 1, OURS, strict=2.48, paper=None)
    assert row.count("not measured") == 2
    cells = row.split("|")
    assert len(cells) == len(iteration.HEADER.split("|"))  # the columns line up with the header
    assert cells[3].strip() == "not measured" and cells[4].split()[1:] == ["not", "measured"]
    assert "40.0x" in cells[2]  # the strict reference is still measured: 2.48 / 0.062


def test_row_with_spyct_ratios_from_the_same_numbers():
    paper = paper_run()
    row = iteration.format_row("mountaincar", 1, OURS, strict=2.48, paper=paper)
    assert "not measured" not in row
    assert len(row.split("|")) == len(iteration.HEADER.split("|"))
    per_it = paper.fit + paper.eval + paper.label  # medians: 0.5 + 3.0 + 0.02
    assert math.isclose(paper.per_iteration, per_it) and math.isclose(per_it, 3.52)
    assert f"{per_it:8.2f} {per_it / OURS['it']:5.1f}x" in row
    assert math.isclose(paper.total, 5.0 + 1.5 + 9.0 + 0.04)
    assert f"{paper.total:9.1f} {paper.total / OURS['run']:5.1f}x" in row


def test_scaled_spyct_evaluation_is_marked():
    paper = paper_run()
    fit, ev, label, per_it, run = iteration.spyct_times(paper, 5.0)
    assert (fit, ev, label) == (paper.fit, 5.0 * paper.eval, paper.label)
    assert math.isclose(per_it, fit + ev + label)
    assert math.isclose(run, paper.total + 4 * 9.0)
    assert "~" in iteration.format_row("acrobot", 1, OURS, 3.0, paper, scale=5.0)
    assert "~" not in iteration.format_row("acrobot", 1, OURS, 3.0, paper)


def test_load_spyct_missing(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "spyct", None)  # import spyct raises ImportError, whatever is installed
    module, why = paper_loop.load_spyct(tmp_path)
    assert module is None and "build_spyct.py" in why


def test_main_without_spyct_prints_not_measured(monkeypatch, capsys):
    """The whole script on a tiny protocol (distill's arguments shrunk), spyct missing."""
    real = iteration.distill

    def small_distill(oracle, name, **kwargs):
        kwargs.update(sampler=iteration.IterOptions(n_base=400, n_samp=50, iterations=1), n_trees=2,
                      eval_episodes=2, test_episodes=2)
        return real(oracle, name, **kwargs)

    monkeypatch.setattr(iteration, "distill", small_distill)
    monkeypatch.setattr(iteration, "load_spyct", lambda lib: (None, "spyct cannot be imported (test)"))
    monkeypatch.setattr(iteration, "our_eval_steps", lambda *a: (1000, 0.01, "auto"))
    iteration.main(["--envs", "mountaincar", "--iterations", "1", "--ref-episodes", "1"])
    out = capsys.readouterr().out
    assert "spyct reference: not measured (spyct cannot be imported (test))" in out
    rows = [line for line in out.splitlines() if line.startswith("mountaincar ")]
    assert len(rows) == 2 and all(r.count("not measured") == 2 for r in rows)


def test_paper_loop_runs_with_spyct():
    """Skips unless spyct is built (``python benchmarks/reference/build_spyct.py``) or installed."""
    spyct, why = paper_loop.load_spyct()
    if spyct is None:
        pytest.skip(why)
    from torchrl_trees import load_oracle

    for name in ("mountaincar", "pendulum"):  # a classification and a regression tree
        run = paper_loop.paper_iter(spyct, load_oracle(name), name, depth=1, n_base=300, n_samp=40,
                                    iterations=1, n_trees=2, n_episodes=1, seed=3)
        assert run.sampling_steps == 300 and len(run.rounds) == 2
        assert run.rounds[0].label_time > 0 and run.rounds[1].label_time == 0
        assert all(r.fit_time > 0 and r.eval_time > 0 and r.env_steps > 0 for r in run.rounds)
        assert math.isfinite(run.best_return) and run.per_iteration > 0 and run.total > run.per_iteration
