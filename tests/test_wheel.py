"""The CLI ships: a wheel installed in a fresh venv, outside the repository, runs the main job.

The wheel is built from a copy of the working tree's package (so the build leaves nothing in the
repository), installed with ``--no-deps`` into a venv made ``--without-pip``, which then reaches this
environment's dependencies (torch, torchrl, hydra, ...) through a ``.pth`` file added after the
install. The venv's own site-packages comes first on ``sys.path``, so the ``torchrl_trees`` it imports
is the wheel's; the tests check that too. Every command runs from an empty folder, with no
``PYTHONPATH``.
"""

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from torchrl_trees.cli import COMMANDS, main

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "torchrl_trees"
BIN = "Scripts" if os.name == "nt" else "bin"
QUICK = ("env=cartpole", "depth=1", "experiment=quick", "logger=none")


def _run(command, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(command, capture_output=True, text=True, timeout=300, **kwargs)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    pytest.importorskip("setuptools")
    if _run([sys.executable, "-m", "pip", "--version"]).returncode != 0:
        pytest.skip("needs pip to build the wheel")
    work = tmp_path_factory.mktemp("wheel")
    src = work / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy2(ROOT / name, src / name)
    shutil.copytree(PACKAGE, src / "torchrl_trees",
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.so"))
    done = _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
                 "-q", "-w", str(work / "dist"), str(src)], cwd=work)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    (path,) = (work / "dist").glob("torchrl_trees-*.whl")
    return path


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory) -> Path:
    import torch

    prefix = tmp_path_factory.mktemp("venv") / "venv"
    done = _run([sys.executable, "-m", "venv", "--without-pip", str(prefix)])
    assert done.returncode == 0, done.stderr[-3000:]
    python = prefix / BIN / "python"
    done = _run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "--no-index",
                 "--no-cache-dir", "-q", str(wheel)], cwd=prefix)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    # only now (pip saw a bare venv): this environment's packages, after the venv's own
    purelib = _run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"])
    paths = dict.fromkeys([sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"],
                           str(Path(torch.__file__).resolve().parents[1])])
    (Path(purelib.stdout.strip()) / "_test_wheel_deps.pth").write_text("\n".join(paths) + "\n")
    return prefix


def _env(prefix: Path, cache: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    return env | {"PATH": os.pathsep.join([str(prefix / BIN), env.get("PATH", "")]),
                  "OMP_NUM_THREADS": "1", "TORCHRL_TREES_CACHE": str(cache)}


@pytest.fixture(scope="module")
def distilled(venv, tmp_path_factory):
    """``torchrl-trees distill`` of the installed wheel, run from an empty folder with an empty kernel cache."""
    folder = tmp_path_factory.mktemp("empty")
    cache = tmp_path_factory.mktemp("kernels")
    proc = _run([str(venv / BIN / "torchrl-trees"), "distill", *QUICK], cwd=folder, env=_env(venv, cache))
    return folder, cache, proc


def test_the_wheel_ships_the_configs_the_oracles_the_c_sources_and_the_command(wheel):
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
        entry_points = next(zf.read(n).decode() for n in names if n.endswith(".dist-info/entry_points.txt"))
    needed = {p.relative_to(ROOT).as_posix() for pattern in ("conf/**/*.yaml", "oracles/zoo/*.pt", "**/*.c")
              for p in PACKAGE.glob(pattern)}
    assert {"torchrl_trees/conf/config.yaml", "torchrl_trees/conf/explain.yaml",
            "torchrl_trees/oracles/zoo/cartpole.pt", "torchrl_trees/fitting/_opct_kernel.c"} <= needed
    assert needed <= names, sorted(needed - names)
    assert "[console_scripts]" in entry_points and "torchrl-trees = torchrl_trees.cli:main" in entry_points


def test_the_installed_command_lists_its_subcommands_and_imports_the_wheel(venv, tmp_path):
    env = _env(venv, tmp_path / "cache")
    proc = _run([str(venv / BIN / "torchrl-trees"), "--help"], cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("usage: torchrl-trees")
    assert all(f"  {name} " in proc.stdout for name in COMMANDS)
    proc = _run([str(venv / BIN / "python"), "-c", "import torchrl_trees; print(torchrl_trees.__file__)"],
                cwd=tmp_path, env=env)
    location = Path(proc.stdout.strip()).resolve()
    assert location.is_relative_to(venv.resolve()) and not location.is_relative_to(ROOT), location


def test_the_installed_command_distils_from_an_empty_folder(distilled, venv):
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from torchrl_trees.experiment import CONF_DIR, config_hash

    folder, cache, proc = distilled
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.startswith("cartpole ITER+OPCT depth 1 seed 0: test return"), proc.stdout
    # the run directory's name and config hash are those of the repository's configs
    with initialize_config_dir(str(CONF_DIR), version_base=None):
        digest = config_hash(compose("config", overrides=list(QUICK)))
    run_dir = folder / "outputs" / "cartpole" / f"iter-opct-d1-s0-{digest}"
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["config_hash"] == digest and summary["test_return_mean"] > 0
    assert {p.name for p in run_dir.iterdir()} >= {"tree.pt", "tree.txt", "config.yaml", "iter.log"}
    assert {p.name for p in folder.iterdir()} == {"outputs"}  # nothing else in the working directory
    # Hydra read the configs shipped in the wheel, not the repository's
    sources = OmegaConf.load(run_dir / ".hydra" / "hydra.yaml").hydra.runtime.config_sources
    (main_source,) = (s for s in sources if s.provider == "main")
    assert main_source.schema == "file", main_source
    assert Path(main_source.path).resolve().is_relative_to(venv.resolve()), main_source.path
    compiler = os.environ.get("TORCHRL_TREES_CC") or os.environ.get("CC") or "cc"
    if shutil.which(compiler):  # the wheel's C sources compiled into the empty cache
        assert list(cache.glob("opct_kernel-*.so")) and list(cache.glob("fused_kernel-*.so"))
        assert "pure-torch" not in proc.stderr, proc.stderr[-3000:]


@pytest.mark.slow
def test_the_installed_command_explains_and_reports_the_run(distilled, venv):
    folder, cache, proc = distilled
    assert proc.returncode == 0, proc.stderr[-3000:]
    env, command = _env(venv, cache), str(venv / BIN / "torchrl-trees")
    done = _run([command, "explain", "run_dir=outputs", "resolution=10", "episodes=2", "tensorboard=false",
                 "progress=false"], cwd=folder, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    (explained,) = folder.glob("outputs/cartpole/*/explain/explain.md")
    assert explained.read_text().strip()
    done = _run([command, "report", "outputs", "--out", "report"], cwd=folder, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "cartpole" in (folder / "report" / "report.md").read_text()


def test_the_command_without_a_known_subcommand_shows_the_usage(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: torchrl-trees {distill,explain,report}")
    assert "train_oracle.py" in out  # oracle training: the repository's example, no subcommand
    assert main([]) == 2 and "usage: torchrl-trees" in capsys.readouterr().err
    assert main(["train"]) == 2 and "unknown subcommand 'train'" in capsys.readouterr().err


def test_report_takes_the_arguments_of_python_m_torchrl_trees_report(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["report", "--help"])
    assert exit_.value.code == 0 and "--out" in capsys.readouterr().out
