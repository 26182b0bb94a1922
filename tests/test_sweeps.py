"""experiment=paper_grid: the paper's grid from one command, shrunk by list overrides; its progress
callback; the launcher presets."""

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from torchrl_trees.envs import PAPER_ENVS
from torchrl_trees.experiment.sweeps import (
    PROGRESS_FILE,
    SweepProgress,
    _sweep_size,
    format_duration,
    sweep_values,
)

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "torchrl_trees" / "conf"  # = torchrl_trees.experiment.CONF_DIR
SHRUNK = ["grid.envs=[mountaincar]", "grid.depths=[1,2]", "grid.seeds=[0]",
          "grid.samplers=[iter,eps]", "grid.trees=[opct]"]


def test_sweep_values_joins_a_list_and_refuses_what_is_not_one():
    assert sweep_values([1, 2, 10]) == "1,2,10"
    assert sweep_values("pendulum") == "pendulum"
    assert sweep_values(OmegaConf.create({"x": ["a", "b"]}).x) == "a,b"
    for bad in ([], [True], [[1, 2]], ["a,b"], {"a": 1}):
        with pytest.raises(ValueError, match="grid"):
            sweep_values(bad)


def test_format_duration():
    assert format_duration(0) == "0:00:00"
    assert format_duration(3600 * 27 + 61) == "27:01:01"
    assert format_duration(None) == "?" and format_duration(float("inf")) == "?"


def _sweep_config(*overrides):
    with initialize_config_dir(str(CONF), version_base=None):
        return compose("config", overrides=list(overrides), return_hydra_config=True)


def test_paper_grid_is_the_papers_grid():
    cfg = _sweep_config("experiment=paper_grid")
    params = {k: cfg.hydra.sweeper.params[k] for k in ("env", "sampler", "tree", "depth", "seed")}
    assert params == {
        "env": "acrobot,cartpole,cartpole_swingup,lunarlander,mountaincar,mountaincar_continuous,pendulum",
        "sampler": "iter,eps,bb", "tree": "opct,cart",
        "depth": "1,2,3,4,5,6,7,8,9,10", "seed": "0,1,2,3,4,5,6,7,8,9",
    }
    assert sorted(params["env"].split(",")) == sorted(PAPER_ENVS)  # the paper's seven, not the control tasks
    assert set(PAPER_ENVS) < {p.stem for p in (CONF / "env").glob("*.yaml")}
    assert cfg.hydra.mode.name == "MULTIRUN"
    assert _sweep_size(cfg) == 7 * 10 * 10 * 3 * 2


def test_list_overrides_shrink_the_grid():
    cfg = _sweep_config("experiment=paper_grid", "grid.envs=[mountaincar,pendulum]",
                        "grid.depths=[1,2,3]", "grid.seeds=[0,1]", "grid.samplers=[iter]",
                        "grid.trees=[opct]")
    assert cfg.hydra.sweeper.params.env == "mountaincar,pendulum"
    assert _sweep_size(cfg) == 2 * 3 * 2


@pytest.mark.parametrize(("launcher", "target"), [
    ("slurm", "SlurmLauncher"), ("submitit_local", "LocalLauncher"), ("joblib", "JoblibLauncher")])
def test_launcher_presets_compose(launcher, target):
    cfg = _sweep_config("experiment=paper_grid", f"hydra/launcher={launcher}")
    assert cfg.hydra.launcher._target_.endswith(target)
    if launcher == "slurm":
        assert cfg.hydra.launcher.cpus_per_task == 1 and cfg.hydra.launcher.partition is None
        assert cfg.hydra.launcher.array_parallelism > 0 and cfg.hydra.launcher.timeout_min > 0
    if launcher == "joblib":
        assert cfg.hydra.launcher.n_jobs == -1  # every local core
    assert cfg.num_threads == 1


def _run_grid(tmp_path, *extra):
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
    proc = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "iter.py"), "experiment=quick", "+grid=paper",
         *SHRUNK, f"hydra.sweep.dir={tmp_path / 'sweep'}", *extra],
        cwd=tmp_path, capture_output=True, text=True, timeout=900,
        env=dict(os.environ, PYTHONPATH=path, PYTHONWARNINGS="ignore", OMP_NUM_THREADS="1"),
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    summaries = [json.loads(p.read_text()) for p in (tmp_path / "sweep").rglob("summary.json")]
    grid = sorted((s["env"], s["sampler"], s["tree"], s["depth"], s["seed"]) for s in summaries)
    assert grid == sorted(("mountaincar", s, "opct", d, 0) for s in ("iter", "eps") for d in (1, 2))
    assert all(s["config"]["eval_episodes"] == 4 for s in summaries)  # experiment=quick's settings
    progress = json.loads((tmp_path / "sweep" / PROGRESS_FILE).read_text())
    assert (progress["total"], progress["done"]) == (4, 4)
    return proc.stdout + proc.stderr


def test_a_shrunk_grid_runs_and_reports_progress(tmp_path):
    log = _run_grid(tmp_path)
    for k in range(1, 5):
        assert f"{k}/4 runs done" in log
    assert "sweep of 4 runs" in log


@pytest.mark.slow
@pytest.mark.parametrize("launcher", ["joblib", "submitit_local"])
def test_a_shrunk_grid_runs_with_a_parallel_launcher(tmp_path, launcher):
    extra = [f"hydra/launcher={launcher}"]
    if launcher == "submitit_local":
        extra += ["hydra.launcher.timeout_min=10"]
    log = _run_grid(tmp_path, *extra)
    if launcher == "joblib":  # the callback runs in the workers, which count summaries
        assert "4/4 runs done" in log


def test_progress_counts_this_sweeps_runs_only(tmp_path, caplog):
    # another sweep's finished runs in the same directory, and one of ours already complete (resumed)
    sweep = tmp_path / "sweep"
    for name in ("other/a", "other/b", "ours/done-before"):
        (sweep / name).mkdir(parents=True)
        (sweep / name / "summary.json").write_text("{}")
    (sweep / "ours" / "new").mkdir()

    def config(run_dir=None):
        return OmegaConf.create({"hydra": {"sweep": {"dir": str(sweep)}, "sweeper": {"_target_": "x.Other"},
                                           "runtime": {"output_dir": None if run_dir is None else str(run_dir)}}})

    progress = SweepProgress(total=3)
    with caplog.at_level(logging.INFO, logger="torchrl_trees.experiment.sweeps"):
        progress.on_multirun_start(config())
        progress.on_job_end(config(sweep / "ours" / "done-before"), None)  # skipped: complete already
        assert "1/3 runs done" in caplog.text
        (sweep / "ours" / "new" / "summary.json").write_text("{}")
        progress.on_job_end(config(sweep / "ours" / "new"), None)
        assert "2/3 runs done" in caplog.text
        progress.on_job_end(config(sweep / "ours" / "failed"), None)  # ended without a summary
    state = json.loads((sweep / PROGRESS_FILE).read_text())
    assert (state["total"], state["done"]) == (3, 2)
    assert state["eta_s"] is not None  # one run finished since the start gives the rate


def test_a_sweep_killed_midway_resumes_to_each_run_complete_once_and_reports_its_summaries(tmp_path):
    # a real kill: a 2 env x 2 depth x 2 seed grid (experiment=quick) is SIGKILLed once 3 runs are
    # complete, then the same command is launched again
    import signal
    import statistics
    import time

    sweep = tmp_path / "sweep"
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
    env = dict(os.environ, PYTHONPATH=path, PYTHONWARNINGS="ignore", OMP_NUM_THREADS="1")
    command = [sys.executable, str(ROOT / "examples" / "iter.py"), "experiment=quick", "+grid=paper",
               "grid.envs=[mountaincar,cartpole]", "grid.depths=[1,2]", "grid.seeds=[0,1]",
               "grid.samplers=[iter]", "grid.trees=[opct]", f"hydra.sweep.dir={sweep}"]
    first = subprocess.Popen(command, cwd=tmp_path, env=env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 600
    while len(list(sweep.rglob("summary.json"))) < 3 and first.poll() is None:
        assert time.monotonic() < deadline, "the first launch made no progress"
        time.sleep(0.05)
    os.killpg(first.pid, signal.SIGKILL)
    first.wait()
    before = {p.parent: p.stat().st_mtime_ns for p in sweep.rglob("summary.json")}
    assert 3 <= len(before) < 8, "the sweep was not killed midway"
    proc = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]

    run_dirs = sorted(p.parent for p in sweep.rglob("summary.json"))
    summaries = {d: json.loads((d / "summary.json").read_text()) for d in run_dirs}
    points = sorted((s["env"], s["depth"], s["seed"]) for s in summaries.values())
    assert points == sorted((e, d, s) for e in ("mountaincar", "cartpole") for d in (1, 2) for s in (0, 1))
    # the runs complete before the kill were skipped, not redone
    assert all((d / "summary.json").stat().st_mtime_ns == t for d, t in before.items())
    for d in run_dirs:  # every run ran to the end once, from a clean start (one log, one attempt)
        log = (d / "iter.log").read_text()
        assert log.count("iteration 0:") == 1, d
    assert sorted(p for p in sweep.glob("*/*") if p.is_dir()) == run_dirs  # no stray run directory
    state = json.loads((sweep / PROGRESS_FILE).read_text())
    assert (state["total"], state["done"]) == (8, 8)

    # the report's Figure 2 numbers against a plain-json recomputation of the same summaries
    out = tmp_path / "report"
    report = subprocess.run([sys.executable, "-m", "torchrl_trees.report", str(sweep), "--out", str(out)],
                            cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert report.returncode == 0, report.stderr[-3000:]
    text = (out / "report.md").read_text()
    assert "Read **8 runs**" in text
    for name in ("mountaincar", "cartpole"):
        section = text.split(f"### {name}\n", 1)[1].split("\n### ", 1)[0]
        rows = {int(line.split("|")[1]): line.split("|")[2].strip() for line in section.splitlines()
                if line.startswith("| 1 ") or line.startswith("| 2 ")}
        for depth in (1, 2):
            values = [s["test_return_mean"] for s in summaries.values() if (s["env"], s["depth"]) == (name, depth)]
            mean, std = rows[depth].split(" ± ")
            assert abs(float(mean) - statistics.fmean(values)) <= 0.006
            assert abs(float(std) - statistics.stdev(values)) <= 0.006
