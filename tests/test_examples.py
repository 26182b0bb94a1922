"""The example scripts run as a user runs them (a subprocess), with tiny overrides."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from torchrl_trees.modules import ObliqueTree

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
QUICK = ("experiment=quick", "env=cartpole", "depth=1")


def run_script(script, *overrides, cwd):
    env = dict(os.environ, PYTHONWARNINGS="ignore", OMP_NUM_THREADS="1")
    return subprocess.run(
        [sys.executable, str(ROOT / "examples" / script), *overrides],
        cwd=cwd, env=env, capture_output=True, text=True, timeout=600,
    )


def assert_quiet_console(proc):
    """The console of a run: its result line and nothing else (no torchrl INFO lines, no warnings)."""
    assert len(proc.stdout.strip().splitlines()) == 1, proc.stdout
    assert "Initialized LazyTensorStorage" not in proc.stdout + proc.stderr
    assert "INFO" not in proc.stdout + proc.stderr and "failed" not in proc.stderr, proc.stderr


def summaries(directory):
    return {p.parent: json.loads(p.read_text()) for p in Path(directory).rglob("summary.json")}


@pytest.mark.parametrize("script", ["iter.py", "eps.py", "bb.py"])
def test_distillation_script_writes_its_outputs(script, tmp_path):
    # no logger override: experiment=quick keeps the default TensorBoard events, as every run does
    proc = run_script(script, "experiment=quick", "env=cartpole", "depth=2", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "cartpole" in proc.stdout and "test return" in proc.stdout
    assert_quiet_console(proc)
    (run_dir, summary), = summaries(tmp_path / "outputs").items()
    # <env>/<sampler>-<tree>-d<depth>-s<seed>-<config hash>
    sampler = script.removesuffix(".py")
    assert run_dir.relative_to(tmp_path / "outputs").as_posix() == (
        f"cartpole/{sampler}-opct-d2-s0-{summary['config_hash']}")
    assert summary["sampler"] == sampler and summary["depth"] == 2
    for key in ("oracle_return", "selection_return", "test_return_mean", "test_return_std",
                "dataset_size", "oracle_queries", "n_parameters", "wall_time"):
        assert key in summary
    assert set(summary["wall_time"]) >= {"fitting", "evaluation", "labelling", "total"}
    tree = ObliqueTree.load(run_dir / "tree.pt")
    assert tree.depth == 2 and tree.n_parameters() == summary["n_parameters"]
    rules = (run_dir / "tree.txt").read_text()
    assert any(name in rules for name in ("x", "x_dot", "theta", "theta_dot"))  # named features
    assert len(list(run_dir.glob("tensorboard/**/events.out.tfevents.*"))) == 1
    config = (run_dir / "config.yaml").read_text()
    assert f"config hash {summary['config_hash']}" in config and "name: cartpole" in config
    assert not list(run_dir.rglob("*.tmp"))  # atomic writes leave no temporary files
    # summary.json is the last result written (the job log goes on): the marker of a complete set
    mtimes = {p.name: p.stat().st_mtime_ns for p in run_dir.rglob("*") if p.is_file() and p.suffix != ".log"}
    assert mtimes["summary.json"] == max(mtimes.values())


@pytest.mark.parametrize("backend", ["csv", "none"])  # tensorboard: the test above
def test_every_logger_keeps_the_results_and_a_quiet_console(backend, tmp_path):
    run_dir = tmp_path / "run"
    proc = run_script("iter.py", *QUICK, f"logger={backend}", f"hydra.run.dir={run_dir}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for name in ("tree.pt", "tree.txt", "summary.json", "config.yaml"):
        assert (run_dir / name).is_file(), name
    written = {p.relative_to(run_dir).parts[0] for p in run_dir.rglob("*") if p.is_file()}
    assert ("csv" in written) == (backend == "csv")
    assert ("tensorboard" in written) == (backend == "tensorboard")
    if backend == "csv":
        rules = (run_dir / "csv" / "texts" / "tree" / "rules0.txt").read_text()
        assert rules.split() == (run_dir / "tree.txt").read_text().split()
    assert proc.stdout.startswith("cartpole ITER+OPCT depth 1 seed 0: test return")
    assert_quiet_console(proc)


def test_sweep_jobs_differing_in_one_option_get_their_own_directories_and_resume(tmp_path):
    sweep = tmp_path / "sweep"
    args = ("-m", *QUICK, "logger=tensorboard", "tree.n_trees=1,2", f"hydra.sweep.dir={sweep}")
    proc = run_script("iter.py", *args, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    first = summaries(sweep)
    assert sorted(s["config"]["n_trees"] for s in first.values()) == [1, 2]  # none overwritten
    assert len({s["config_hash"] for s in first.values()}) == 2
    one, two = sorted(first, key=lambda d: first[d]["config"]["n_trees"])
    assert one.name.startswith("iter-opct-d1-s0-") and one.name != two.name

    # the n_trees=2 run is killed midway: no summary, a half-written log and a stray event file
    (two / "summary.json").unlink()
    with (two / "iter.log").open("a") as log:
        log.write("a line of the killed attempt\n")
    events = next(two.glob("tensorboard/**/events.out.tfevents.*"))
    events.with_name(events.name + ".killed").write_bytes(b"")
    (two / ".tree.pt.abc.tmp").write_bytes(b"half")
    kept = {p.name: p.stat().st_mtime_ns for p in one.iterdir() if p.is_file() and p.suffix != ".log"}
    one_log = (one / "iter.log").read_text()

    proc = run_script("iter.py", *args, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.strip().splitlines()
    assert sum(line.startswith(f"skipping {one}, complete") for line in lines) == 1
    assert sum(line.startswith("cartpole ITER+OPCT") for line in lines) == 1  # only the killed one ran
    # the complete run is untouched, the killed one is complete once, from a clean start
    assert {p.name: p.stat().st_mtime_ns for p in one.iterdir() if p.is_file() and p.suffix != ".log"} == kept
    appended = (one / "iter.log").read_text().removeprefix(one_log)  # the log records the skip
    assert appended.count("\n") == 1 and "skipping" in appended and "complete" in appended
    again = summaries(sweep)
    assert set(again) == {one, two} and again[one] == first[one]
    assert again[two]["config_hash"] == first[two]["config_hash"]
    assert len(list(two.rglob("events.out.tfevents.*"))) == 1
    assert not list(two.glob(".*.tmp"))
    log = (two / "iter.log").read_text()
    assert "killed attempt" not in log and log.count("iteration 0:") == 1


def test_a_directory_holding_another_configs_run_is_refused(tmp_path):
    run_dir = tmp_path / "run"
    proc = run_script("iter.py", *QUICK, "logger=none", f"hydra.run.dir={run_dir}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    before = (run_dir / "summary.json").read_text()
    tree = (run_dir / "tree.pt").read_bytes()
    proc = run_script("iter.py", *QUICK, "logger=none", "seed=1", f"hydra.run.dir={run_dir}", cwd=tmp_path)
    assert proc.returncode != 0
    assert "already holds a complete run of another config" in proc.stderr
    assert (run_dir / "summary.json").read_text() == before and (run_dir / "tree.pt").read_bytes() == tree


def test_an_sb3_checkpoint_is_the_oracle(tmp_path):
    from torchrl_trees.distillation import derive_seed
    from torchrl_trees.oracles import from_sb3
    from torchrl_trees.rollout import evaluate

    model = DATA / "a2c_cartpole.zip"  # a small SB3 A2C CartPole model shipped as a test fixture
    run_dir = tmp_path / "run"
    proc = run_script("iter.py", *QUICK, "logger=none", "oracle=sb3", f"oracle.path={model}",
                      "evaluate_oracle=true", f"hydra.run.dir={run_dir}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["config"]["oracle"]["algorithm"] == "sb3"
    # the oracle measured is that model (the shipped PPO would score 500 on every episode)
    expected = evaluate(from_sb3(model, env="cartpole"), "cartpole", episodes=4,
                        seed=derive_seed(0, "test"), record_observations=False, progress=False)
    assert summary["oracle_return"] == pytest.approx(float(expected.returns.double().mean()))
    assert summary["oracle_return"] < 475
    # an SB3 model of another env is refused before any work, and leaves no run directory
    proc = run_script("iter.py", "experiment=quick", "env=pendulum", "oracle=sb3",
                      f"oracle.path={model}", f"hydra.run.dir={tmp_path / 'bad'}", cwd=tmp_path)
    assert proc.returncode != 0 and "pendulum" in proc.stderr
    assert not (tmp_path / "bad").exists()


SLOW = pytest.mark.slow  # the explicit run directory's cleanup is the same path for every refusal


@pytest.mark.parametrize(("overrides", "message", "explicit_run_dir"), [
    (["depth=0"], "depth must be an integer >= 1", True),  # every option: tests/test_configs.py
    (["depth=0"], "depth must be an integer >= 1", False),
    pytest.param(["env=cartpole", "oracle=td3"], "the shipped cartpole oracle is PPO, not TD3", True, marks=SLOW),
    (["env=cartpole", "oracle=td3"], "the shipped cartpole oracle is PPO, not TD3", False),
    pytest.param(["+eval_episode=10"], "unknown option 'eval_episode' (added by '+eval_episode=10')", True,
                 marks=SLOW),
    (["+eval_episode=10"], "unknown option 'eval_episode' (added by '+eval_episode=10')", False),  # a typo
])
def test_bad_config_fails_with_a_clear_message_and_leaves_nothing(overrides, message, explicit_run_dir, tmp_path):
    run_dir = tmp_path / "run"
    extra = [f"hydra.run.dir={run_dir}"] if explicit_run_dir else []  # else outputs/<env>/<run>
    proc = run_script("iter.py", "experiment=quick", *overrides, *extra, cwd=tmp_path)
    assert proc.returncode != 0 and message in proc.stderr
    assert "Traceback" not in proc.stderr  # a refusal is its message, not a stack
    assert not run_dir.exists()
    outputs = tmp_path / "outputs"  # Hydra's root stays (it may hold other runs), emptied of this run's folders
    assert (sorted(outputs.rglob("*")) if outputs.exists() else []) == []  # no empty outputs/<env>/
    assert {p.name for p in tmp_path.iterdir()} <= {"outputs"}


def test_discarding_a_run_dir_removes_only_the_parents_it_leaves_empty(tmp_path, monkeypatch):
    from torchrl_trees.experiment.runner import _discard_unused_run_dir

    def hydra_run_dir(path):
        (path / ".hydra").mkdir(parents=True)
        (path / ".hydra" / "config.yaml").write_text("depth: 0\n")
        (path / "iter.log").touch()
        return path

    monkeypatch.chdir(tmp_path)
    kept = tmp_path / "outputs" / "pendulum" / "done" / "summary.json"
    kept.parent.mkdir(parents=True)
    kept.touch()
    _discard_unused_run_dir(hydra_run_dir(tmp_path / "outputs" / "pendulum" / "new"))
    _discard_unused_run_dir(hydra_run_dir(tmp_path / "outputs" / "cartpole" / "a" / "b"))
    _discard_unused_run_dir(Path("outputs") / "missing")  # nothing there: nothing done
    assert sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*")) == [
        "outputs", "outputs/pendulum", "outputs/pendulum/done", "outputs/pendulum/done/summary.json"]
    outside = tmp_path.parent / f"{tmp_path.name}-elsewhere"
    _discard_unused_run_dir(hydra_run_dir(outside / "run"))  # outside the working directory: the run dir only
    assert outside.is_dir() and not any(outside.iterdir())
    outside.rmdir()


def test_unknown_group_option_lists_the_valid_ones(tmp_path):
    proc = run_script("iter.py", "sampler=dagger", cwd=tmp_path)
    assert proc.returncode != 0 and "Available options" in proc.stderr
