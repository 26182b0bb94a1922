"""The report's numbers against an independent recomputation from the summary files.

One real (tiny) sweep: 2 envs x 2 samplers x 2 depths x 2 seeds of examples/iter.py with
experiment=quick; then parts of it are removed or broken: one method is not run for one env, one
run is incomplete (no summary.json), one summary is corrupt, one lacks its fields.
"""

import json
import math
import os
import re
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

import pytest

from torchrl_trees.report import paper, write_report

ROOT = Path(__file__).resolve().parents[2]
MISSING = "—"


def _env():
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
    return dict(os.environ, PYTHONPATH=path, PYTHONWARNINGS="ignore", OMP_NUM_THREADS="1")


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """The sweep after the damage, and what was done to it."""
    base = tmp_path_factory.mktemp("sweep")
    proc = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "iter.py"), "-m", "experiment=quick",
         "env=mountaincar,pendulum", "sampler=iter,eps", "depth=1,2", "seed=0,1",
         "evaluate_oracle=true", f"hydra.sweep.dir={base}"],
        cwd=base, env=_env(), capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    where = {}
    for path in base.rglob("summary.json"):
        s = json.loads(path.read_text())
        where[(s["env"], s["sampler"], s["depth"], s["seed"])] = path.parent
    assert len(where) == 16
    for (env, sampler, _, _), run_dir in where.items():  # EPS was not run for pendulum
        if (env, sampler) == ("pendulum", "eps"):
            shutil.rmtree(run_dir)
    (where["mountaincar", "iter", 2, 1] / "summary.json").unlink()  # killed before the end
    (where["mountaincar", "eps", 1, 1] / "summary.json").write_text('{"env": "mountaincar", ')
    lacking = base / "stray" / "summary.json"
    lacking.parent.mkdir()
    lacking.write_text(json.dumps({"env": "pendulum", "sampler": "iter", "depth": 1}))
    return base


@pytest.fixture(scope="module")
def report(sweep, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    proc = subprocess.run(
        [sys.executable, "-m", "torchrl_trees.report", str(sweep), "--out", str(out), "--tensorboard"],
        cwd=out, env=_env(), capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "1 incomplete run directories" in proc.stderr
    return out


def summaries(sweep):
    """The valid summaries, read with plain json (what the report must have used)."""
    found = []
    for path in sweep.rglob("summary.json"):
        try:
            s = json.loads(path.read_text())
        except json.JSONDecodeError:
            continue
        if "test_return_mean" in s:
            found.append(s)
    return found


def sections(text):
    """``{heading: [table rows as lists of cells]}`` for every Markdown table under a heading."""
    out, heading = {}, None
    for line in text.splitlines():
        if line.startswith("#"):
            heading = line.lstrip("#").strip()
        elif line.startswith("|") and not line.startswith("|---"):
            out.setdefault(heading, []).append([c.strip() for c in line.strip("|").split("|")])
    return {h: [dict(zip(rows[0], r, strict=True)) for r in rows[1:]] for h, rows in out.items()}


def close(text, value):
    return abs(float(text) - value) <= 0.006  # printed with 2 decimals


# -- an independent recomputation ------------------------------------------------------------------
def cells(runs, key="test_return_mean"):
    by = {}
    for s in runs:
        by.setdefault((s["env"], f"{s['sampler'].upper()}+{s['tree'].upper()}", s["depth"]), []).append(s[key])
    return by


def expected_seeds(runs, env):
    return len({s["seed"] for s in runs if s["env"] == env})


def min_depth(runs, env, method, criterion, key):
    by = cells(runs, key)
    depths = sorted({s["depth"] for s in runs if s["env"] == env})
    if not any(k[:2] == (env, method) for k in by):
        return MISSING
    if criterion == "solved":
        ref = next(s["reward_threshold"] for s in runs if s["env"] == env)
        ok = lambda m: m >= ref  # noqa: E731
    else:
        ref = statistics.mean(s["oracle_return"] for s in runs if s["env"] == env)
        ok = lambda m: m > ref  # noqa: E731
    gap, deepest = False, None
    for d in depths:
        values = by.get((env, method, d), [])
        if len(values) < expected_seeds(runs, env):
            gap = True
            continue
        deepest = d
        if ok(statistics.mean(values)):
            return f"{d}{'*' if gap else ''}"
    # not reached: "d+" with d the deepest depth this method ran completely (not the env's deepest)
    return f"{deepest}+{'*' if gap else ''}"


def test_the_damage_is_what_the_test_thinks(sweep):
    runs = summaries(sweep)
    assert len(runs) == 16 - 4 - 2  # pendulum EPS gone, one incomplete, one corrupt
    by = cells(runs)
    assert len(by["mountaincar", "ITER+OPCT", 2]) == 1 and len(by["mountaincar", "EPS+OPCT", 1]) == 1


def test_header_counts_runs_and_skips(report, sweep):
    text = (report / "report.md").read_text()
    assert "Read **10 runs**" in text and str(sweep) in text
    assert "**1 incomplete run directories**" in text
    assert "skipped **2 summaries**" in text
    assert "stray" in text and "JSONDecodeError" in text
    assert (report / "figure2_test.png").stat().st_size > 10_000
    assert list((report / "tb").glob("events.out.tfevents.*"))


def test_figure2_numbers_equal_a_recomputation(report, sweep):
    runs, tables = summaries(sweep), sections((report / "report.md").read_text())
    by = cells(runs)
    for env in ("mountaincar", "pendulum"):
        rows = tables[env]
        assert [int(r["depth"]) for r in rows] == [1, 2]
        for row in rows:
            for method in ("ITER+OPCT", "EPS+OPCT"):
                values = by.get((env, method, int(row["depth"])))
                text = row[method]
                if values is None:
                    assert text == MISSING
                    continue
                m = re.fullmatch(r"(-?[\d.]+)(?: ± ([\d.]+))?(?: \(n=(\d)/(\d)\))?", text)
                assert m, text
                assert close(m[1], statistics.mean(values))
                if len(values) > 1:
                    assert close(m[2], statistics.stdev(values))
                else:
                    assert m[2] is None
                if len(values) < expected_seeds(runs, env):
                    assert (int(m[3]), int(m[4])) == (len(values), expected_seeds(runs, env))
                else:
                    assert m[3] is None
    assert tables["pendulum"][0]["EPS+OPCT"] == MISSING  # not run, never a number


def test_figure2_fidelity_beside_each_method_equals_a_recomputation(report, sweep):
    runs, tables = summaries(sweep), sections((report / "report.md").read_text())
    for s in runs:  # accuracy for MountainCar's discrete actions, R^2 for Pendulum's torque
        s["fid"] = s["fidelity"]["accuracy" if s["env"] == "mountaincar" else "r2"]
    by = cells(runs, "fid")
    for env in ("mountaincar", "pendulum"):
        for row in tables[env]:
            for method in ("ITER+OPCT", "EPS+OPCT"):
                values, text = by.get((env, method, int(row["depth"]))), row[f"{method} fidelity"]
                if values is None:
                    assert text == MISSING
                    continue
                m = re.fullmatch(r"(-?[\d.]+)(?: ± ([\d.]+))?(?: \(n=\d/\d\))?", text)
                assert m and abs(float(m[1]) - statistics.mean(values)) <= 0.0006, text


@pytest.mark.parametrize("criterion", ["solved", "surpass"])
@pytest.mark.parametrize("value", ["test", "selection"])
def test_table2_equals_a_recomputation(report, sweep, criterion, value):
    runs, tables = summaries(sweep), sections((report / "report.md").read_text())
    label = "2a" if criterion == "solved" else "2b"
    name = "held-out test return" if value == "test" else "selection return"
    (heading,) = [h for h in tables if h.startswith(f"Table {label}") and name in h]
    rows = {r["env"]: r for r in tables[heading]}
    key = "test_return_mean" if value == "test" else "selection_return"
    published = paper.TABLE_2A if criterion == "solved" else paper.TABLE_2B
    for env in ("mountaincar", "pendulum"):
        for method, pm in (("ITER+OPCT", ("iter", "opct")), ("EPS+OPCT", ("eps", "opct"))):
            assert rows[env][method] == min_depth(runs, env, method, criterion, key), (env, method)
            assert rows[env][f"{method} (paper)"] == published[env][pm]
    assert rows["pendulum"]["EPS+OPCT"] == MISSING
    assert rows["**sum**"]["EPS+OPCT"] == MISSING  # a column with a missing entry has no sum
    entries = [rows[e]["ITER+OPCT"] for e in ("mountaincar", "pendulum")]
    total = sum(int(e.rstrip("+*")) for e in entries)
    suffix = ("+" if any("+" in e for e in entries) else "") + ("*" if any("*" in e for e in entries) else "")
    assert rows["**sum**"]["ITER+OPCT"] == f"{total}{suffix}"
    paper_total = sum(paper.depth_value(published[e][("iter", "opct")])[0] for e in ("mountaincar", "pendulum"))
    assert rows["**sum**"]["ITER+OPCT (paper)"].rstrip("+") == str(paper_total)


def test_table3_equals_a_recomputation(report, sweep):
    runs, tables = summaries(sweep), sections((report / "report.md").read_text())
    (heading,) = [h for h in tables if h.startswith("Table 3")]
    rows = {(r["env"], r["method"]): r for r in tables[heading]}
    assert set(rows) == {("mountaincar", "ITER+OPCT"), ("mountaincar", "EPS+OPCT"), ("pendulum", "ITER+OPCT")}
    for (env, method), row in rows.items():
        mine = [s for s in runs if s["env"] == env and f"{s['sampler'].upper()}+{s['tree'].upper()}" == method]
        assert int(row["runs"]) == len(mine)
        for col, key in (("total [s]", "total"), ("fitting [s]", "fitting"),
                         ("evaluation [s]", "evaluation"), ("labelling [s]", "labelling")):
            assert math.isclose(float(row[col]), statistics.mean(s["wall_time"][key] for s in mine), rel_tol=1e-3, abs_tol=1e-9)
        fit = statistics.mean(statistics.mean(h["fit_time"] for h in s["history"]) for s in mine)
        assert math.isclose(float(row["fit / it [s]"]), fit, rel_tol=1e-3)
        assert float(row["iterations"]) == statistics.mean(len(s["history"]) for s in mine)
        # one seed's runs summed over the grid's depths, for the seeds that have every depth
        sums = [sum(s["wall_time"]["total"] for s in mine if s["seed"] == seed) for seed in (0, 1)
                if sum(1 for s in mine if s["seed"] == seed) == 2]
        assert math.isclose(float(row["all depths [s]"]), statistics.mean(sums), rel_tol=1e-3)
    assert rows["mountaincar", "ITER+OPCT"]["paper t_run [s]"] == "849.90 ± 19.79"
    assert rows["pendulum", "ITER+OPCT"]["paper t_run [s]"] == MISSING


def test_table4_tree_parameters_at_the_solved_depth(report, sweep):
    runs, tables = summaries(sweep), sections((report / "report.md").read_text())
    (heading,) = [h for h in tables if h.startswith("Table 4")]
    for row in tables[heading]:
        env, method = row["env"], row["method"]
        solved = min_depth(runs, env, method, "solved", "test_return_mean")
        assert row["solved depth"] == solved
        if solved == MISSING or "+" in solved:
            assert row["tree parameters"] == MISSING
        else:
            d = int(solved.rstrip("*"))
            counts = [s["n_parameters"] for s in runs if s["env"] == env and s["depth"] == d
                      and f"{s['sampler'].upper()}+{s['tree'].upper()}" == method]
            assert float(row["tree parameters"]) == pytest.approx(statistics.mean(counts), abs=0.05)
        assert int(row["oracle parameters"]) > 100  # a neural network, not a tree
        assert int(row["paper: oracle parameters"]) == paper.TABLE_4[env][2]


def test_published_sums_match_the_transcribed_entries():
    for table, sums in ((paper.TABLE_2A, paper.TABLE_2A_SUMS), (paper.TABLE_2B, paper.TABLE_2B_SUMS)):
        for method, published in sums.items():
            values = [paper.depth_value(table[env][method]) for env in paper.ENV_ORDER]
            total = f"{sum(d for d, _ in values)}{'+' if any(p for _, p in values) else ''}"
            assert total == published, method


def test_an_empty_sweep_gives_a_report_without_tables(tmp_path):
    (tmp_path / "sweep" / "env" / "run" / ".hydra").mkdir(parents=True)
    text = write_report(tmp_path / "sweep", tmp_path / "out").read_text()
    assert "Read **0 runs**" in text and "**1 incomplete run directories**" in text
    assert "| depth |" not in text


def test_a_missing_sweep_dir_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        write_report(tmp_path / "nope", tmp_path / "out")
