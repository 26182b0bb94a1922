"""Build spyct 1.0 (the OPCT package the paper's code used) from its public source, for the benchmarks.

spyct is no longer served by PyPI, and the C files its repository ships (``cythonized/``, generated
by Cython 0.29.22) do not compile on Python 3.11+ (``longintrepr.h`` moved). This script builds it
from the ``.pyx`` sources with a current Cython into ``benchmarks/reference/_build/`` (gitignored;
nothing is installed into the environment), where ``benchmarks/iteration.py`` finds it.

Source: https://github.com/knowledge-technologies/spyct, commit ``058e738`` (2021-08-30, "Default
changed -> balanced_classes = True"), BSD 3-Clause licence (its ``LICENSE`` is copied beside the
build). Get it with ``git clone https://github.com/knowledge-technologies/spyct`` and pass the clone
as ``--source`` (any checkout: the commit is exported with ``git archive``, whatever is checked
out), or a bare mirror as ``--git-dir``; with neither, the script clones it itself.

Patch step: no source file is changed. The repository's own build scripts are replaced:
``setup.py`` compiles the shipped Cython-0.29.22 C files (they do not compile on 3.11+) and
``cythonizer.py`` imports ``distutils`` (gone in 3.12). Here each ``spyct/*.pyx`` is cythonized with
``cythonizer.py``'s directives (``language_level=3, cdivision, no wraparound / boundscheck /
initializedcheck``) plus ``legacy_implicit_noexcept=True``, which keeps Cython 0.29's semantics for
spyct's ``cdef void`` helpers (Cython 3 would add an exception check after every call; the
released spyct had none), and compiled with setuptools and the system C compiler.

Cython: :data:`CYTHON_VERSION` (pinned), installed with pip into ``_build/cython`` when the
environment has no Cython of that version.

Run: ``python benchmarks/reference/build_spyct.py [--source CLONE | --git-dir MIRROR.git]
[--force]`` (about 1.5 minutes on 2 cores). Needs git, a C compiler, numpy, scipy, scikit-learn
and joblib (spyct's dependencies, all in this project's environment).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tarfile
import tempfile
import textwrap
from pathlib import Path

HERE = Path(__file__).resolve().parent
BUILD = HERE / "_build"
#: where the importable package lands: BUILD / "lib" / "spyct"
LIB = BUILD / "lib"
REPO_URL = "https://github.com/knowledge-technologies/spyct"
COMMIT = "058e7380f353a06bf312613472e82fc5abd65315"
LICENSE = "BSD-3-Clause"
CYTHON_VERSION = "3.3.2"
MODULES = ("_math", "_matrix", "data", "grad_split", "clustering", "node")
#: cythonizer.py's directives at COMMIT, plus legacy_implicit_noexcept (see the module docstring)
DIRECTIVES = {
    "language_level": 3,
    "cdivision": True,
    "wraparound": False,
    "boundscheck": False,
    "initializedcheck": False,
    "profile": False,
    "legacy_implicit_noexcept": True,
}

_SETUP = textwrap.dedent("""\
    import json, sys
    from setuptools import Extension, setup
    from Cython.Build import cythonize
    modules, directives = json.loads(sys.argv[1]), json.loads(sys.argv[2])
    exts = [Extension(f"spyct.{m}", [f"spyct/{m}.pyx"]) for m in modules]
    setup(name="spyct-tstepi", version="1.0", packages=["spyct"],
          ext_modules=cythonize(exts, compiler_directives=directives, force=True, build_dir="cy", quiet=True),
          script_args=["build_ext", "--inplace", "-j", str(__import__("os").cpu_count() or 1)])
""")


def run(cmd: list[str], label: str | None = None, **kwargs) -> subprocess.CompletedProcess:
    print("+", label or " ".join(cmd), flush=True)
    return subprocess.run(cmd, check=True, **kwargs)


def export_source(dest: Path, source: Path | None, git_dir: Path | None) -> None:
    """``git archive COMMIT`` of a clone, a bare mirror, or a fresh clone of :data:`REPO_URL`."""
    if source is not None:
        git = ["git", "-C", str(source)]
    elif git_dir is not None:
        git = ["git", f"--git-dir={git_dir}"]
    else:
        clone = BUILD / "spyct.git"
        if not clone.exists():
            run(["git", "clone", "--bare", REPO_URL, str(clone)])
        git = ["git", f"--git-dir={clone}"]
    full = subprocess.run([*git, "rev-parse", f"{COMMIT}^{{commit}}"], check=True, capture_output=True,
                          text=True).stdout.strip()
    if full != COMMIT:
        raise SystemExit(f"commit {COMMIT} resolves to {full} in that repository")
    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    with tempfile.TemporaryFile() as tar:
        subprocess.run([*git, "archive", "--format=tar", COMMIT], check=True, stdout=tar)
        tar.seek(0)
        with tarfile.open(fileobj=tar) as archive:
            if hasattr(tarfile, "data_filter"):
                archive.extractall(dest, filter="data")
            else:  # Python < 3.11.4: the archive is git's own export of one commit
                archive.extractall(dest)


def cython_path() -> str | None:
    """A PYTHONPATH entry holding Cython :data:`CYTHON_VERSION` (``None``: the environment's is it)."""
    try:
        import Cython

        if Cython.__version__ == CYTHON_VERSION:
            return None
    except ImportError:
        pass
    target = BUILD / "cython"
    probe = [sys.executable, "-c", "import Cython; print(Cython.__version__)"]
    have = subprocess.run(probe, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(target)})
    if have.stdout.strip() != CYTHON_VERSION:
        if target.exists():
            shutil.rmtree(target)
        run([sys.executable, "-m", "pip", "install", "--quiet", "--target", str(target), f"Cython=={CYTHON_VERSION}"])
    return str(target)


def build(source: Path | None, git_dir: Path | None, force: bool) -> Path:
    info_file = LIB / "spyct" / "BUILD_INFO.json"
    if info_file.exists() and not force:
        info = json.loads(info_file.read_text())
        if info.get("commit") == COMMIT and info.get("python") == platform.python_version():
            print(f"already built: {LIB / 'spyct'} ({info['commit'][:7]}, Cython {info['cython']}); --force rebuilds")
            return LIB
    src = BUILD / f"src-{COMMIT[:7]}"
    export_source(src, source, git_dir)
    extra = cython_path()
    env = dict(os.environ)
    if extra:
        env["PYTHONPATH"] = extra + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    log = BUILD / "build.log"
    with log.open("w") as out:
        try:
            run([sys.executable, "-c", _SETUP, json.dumps(MODULES), json.dumps(DIRECTIVES)], cwd=src, env=env,
                stdout=out, stderr=subprocess.STDOUT,
                label=f"cythonize + compile {', '.join(MODULES)} in {src} (log: {log})")
        except subprocess.CalledProcessError:
            print("".join(log.read_text().splitlines(keepends=True)[-40:]), file=sys.stderr)
            raise SystemExit(f"the build failed; the whole log is {log}") from None
    out = LIB / "spyct"
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    for f in (src / "spyct").iterdir():
        if f.suffix in (".py", ".so", ".pyd") or f.name.endswith(".pxd"):
            shutil.copy2(f, out / f.name)
    shutil.copy2(src / "LICENSE", out / "LICENSE")
    import numpy

    version = subprocess.run([sys.executable, "-c", "import Cython; print(Cython.__version__)"], env=env,
                             capture_output=True, text=True, check=True).stdout.strip()
    info = {"package": "spyct-tstepi 1.0", "repository": REPO_URL, "commit": COMMIT, "license": LICENSE,
            "cython": version, "directives": DIRECTIVES, "python": platform.python_version(),
            "numpy": numpy.__version__, "source_patches": "none (build scripts replaced, see build_spyct.py)"}
    info_file.write_text(json.dumps(info, indent=2) + "\n")
    check(LIB)
    print(f"built {out} (commit {COMMIT[:7]}, Cython {version}); benchmarks/iteration.py finds it there")
    return LIB


def check(lib: Path) -> None:
    """Import the build in a fresh interpreter and fit one small tree."""
    code = textwrap.dedent("""\
        import sys; sys.path.insert(0, sys.argv[1])
        import numpy as np, spyct
        rng = np.random.default_rng(0)
        x = rng.normal(size=(2000, 4)).astype(np.float32)
        y = (x @ np.array([1.0, -2.0, 0.5, 3.0]) > 0).astype(int)
        model = spyct.Model(max_depth=2, num_trees=1, random_state=0).fit(x, np.eye(2)[y])
        acc = float((model.predict(x).argmax(1) == y).mean())
        assert acc > 0.95, acc
        print(f"check: spyct from {spyct.__file__}, depth-2 tree, training accuracy {acc:.3f}")
    """)
    run([sys.executable, "-c", code, str(lib)], label="check: import the build, fit one tree")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--source", type=Path, help="a git clone of spyct (any checkout)")
    where.add_argument("--git-dir", type=Path, help="a bare git mirror of spyct")
    parser.add_argument("--force", action="store_true", help="rebuild even if a build of the commit exists")
    args = parser.parse_args()
    build(args.source, args.git_dir, args.force)


if __name__ == "__main__":
    main()
