"""A user's clone has the repository only (no sibling ``shared/``): the suite must collect and pass there.

The repository is copied file by file (``git ls-files``) into a folder with nothing beside it, and
pytest runs there on its own tests.
"""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def clone(tmp_path_factory) -> Path:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("needs git and a git checkout to list the repository's files")
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    dest = tmp_path_factory.mktemp("lonely") / "torchrl-trees"
    for name in filter(None, files.decode().split("\0")):
        if (ROOT / name).is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, dest / name)
    assert not (dest.parent / "shared").exists()
    return dest


def _pytest(clone: Path, *args: str) -> subprocess.CompletedProcess:
    env = {"PATH": "/usr/bin:/bin", "PYTHONPATH": str(clone), "HOME": str(clone.parent)}
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args],
                          cwd=clone, env=env, capture_output=True, text=True, timeout=600)


def test_the_suite_collects_without_shared(clone):
    done = _pytest(clone, "--collect-only")
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "error" not in done.stdout.lower().splitlines()[-1]


def test_tests_that_use_the_papers_checkpoints_skip_or_use_shipped_fixtures(clone):
    # every test module that reads the paper's SB3 checkpoints (from TORCHRL_TREES_SB3_DATA, by default
    # shared/ beside the clone), run in the lonely clone: they must skip there or use shipped fixtures
    users = sorted(str(p.relative_to(clone)) for p in (clone / "tests").rglob("test_*.py")
                   if "TORCHRL_TREES_SB3_DATA" in p.read_text() and p.name != Path(__file__).name)
    assert users, "expected tests that use SB3 checkpoints"
    done = _pytest(clone, *users, "-x", "-rs")
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
    assert " failed" not in done.stdout and " error" not in done.stdout.lower().splitlines()[-1]
