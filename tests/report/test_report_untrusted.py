"""The report on hostile sweeps: summaries are data, never markup, never a pointer to a file to open.

Summaries here are written by hand (no distillation runs): a few valid ones, and ones whose names
carry Markdown/HTML, whose oracle path names a file, whose numbers or nesting are out of bounds.
"""

import copy
import json
import logging
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from torchrl_trees.report import build, write_report
from torchrl_trees.report.grid import Grid
from torchrl_trees.report.summaries import Run, Sweep

ROOT = Path(__file__).resolve().parents[2]

HOSTILE = [
    "<script>alert(1)</script>",
    "a|b|c",
    "line\n# heading from the data",
    "# heading from the data",
    "![x](http://evil.example/x.png)",
    "`tick` ``two`` ```three```",
    "<img src=x onerror=alert(1)>",
    "[link](http://evil.example)",
    "*bold* _under_ \\|",
]

GOOD = {
    "env": "mountaincar", "sampler": "iter", "tree": "opct", "depth": 1, "seed": 0,
    "reward_threshold": -110.0, "oracle_return": -100.0, "selection_return": -105.0,
    "test_return_mean": -106.0, "n_parameters": 5,
    "wall_time": {"fitting": 1.0, "evaluation": 1.0, "labelling": 1.0, "total": 3.0},
    "history": [{"fit_time": 0.1, "eval_time": 0.1, "label_time": 0.1}],
    "config": {"oracle": {"algorithm": "dqn", "path": None}, "n_samples": 100},
}

OUR_HEADINGS = re.compile(r"#{1,3} (Distillation report|Definitions|Figure 2: |Table [234]|Settings$|"
                          r"Skipped$|mountaincar$|pendulum$)")


def summary(**changes):
    s = copy.deepcopy(GOOD)
    for key, value in changes.items():
        s[key] = value
    return s


def write(directory: Path, content) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / "summary.json"
    path.write_text(content if isinstance(content, str) else json.dumps(content))
    return path


def strip_code_spans(line: str) -> str:
    """``line`` without its inline code spans (CommonMark: a run of n backticks to the next run of n)."""
    return re.sub(r"(?<!`)(`+)(?!`).*?(?<!`)\1(?!`)", "", line)


def unescaped_pipes(line: str) -> int:
    return len(re.findall(r"(?<!\\)(?:\\\\)*\|", line))


def check_markdown_is_inert(text: str, headings=OUR_HEADINGS) -> None:
    """No heading, HTML, image, link or table cell that the data made; code spans closed on their line."""
    lines = text.splitlines()
    for line in lines:
        if line.startswith("#"):
            assert headings.match(line), line
        if line == "![Figure 2](figure2_test.png)":
            continue
        outside = strip_code_spans(line)
        assert "<" not in outside, line  # no HTML outside code spans (< is &lt;)
        assert not re.search(r"(?<!\\)\[[^\]]*(?<!\\)\]\(", outside), line  # no [..]( or ![..](
        assert not re.search(r"(?<!\\)`", outside), line  # every backtick in a closed span
    table: list[str] = []
    for line in [*lines, ""]:  # every row of a table has as many cells as its header
        if line.startswith("|"):
            table.append(line)
        elif table:
            assert len({unescaped_pipes(row) for row in table}) == 1, table
            table = []
    try:
        import markdown
    except ImportError:
        return
    html = markdown.markdown(text, extensions=["tables"])
    assert "<script" not in html and "<img src=x" not in html and "<a href" not in html
    assert html.count("<img ") == text.count("![Figure 2](figure2_test.png)")
    assert len(re.findall(r"<h[1-6]>", html)) == sum(line.startswith("#") for line in lines)


def test_hostile_names_and_paths_reach_the_report_inert(tmp_path):
    sweep = tmp_path / "sweep"
    # two valid runs whose settings carry markup: a shared key, and a value that differs between them
    write(sweep / "good" / "s0", summary(config={**GOOD["config"], "note": HOSTILE[0], HOSTILE[1]: "x"}))
    write(sweep / "good" / "s1", summary(seed=1, config={**GOOD["config"], "note": HOSTILE[5], HOSTILE[1]: "x"}))
    # names with markup: refused (skipped, listed with the reason, which quotes the name)
    for i, name in enumerate(HOSTILE):
        write(sweep / "env" / str(i), summary(env=name))
        write(sweep / "sampler" / str(i), summary(sampler=name))
        write(sweep / "tree" / str(i), summary(tree=name))
        write(sweep / "algorithm" / str(i), summary(config={"oracle": {"algorithm": name, "path": None}}))
    # a run directory whose own name is markup (with a newline), holding a corrupt summary
    write(sweep / "dirs" / "a|b `c` <script>x</script>\n# heading from the data ![](http://evil.example/x.png)",
          '{"env": ')
    (sweep / "dirs" / "empty <script> | # heading from the data").mkdir()  # incomplete
    text = write_report(sweep, tmp_path / "out").read_text()
    check_markdown_is_inert(text)
    assert "Read **2 runs**" in text and f"skipped **{4 * len(HOSTILE) + 1} summaries**" in text
    assert "| mountaincar |" in text  # the good runs are tabulated


def test_the_tables_escape_names_of_runs_built_in_python(tmp_path):
    """Runs made in Python skip the summary checks: the tables escape their names all the same."""
    runs = []
    for i, name in enumerate(HOSTILE):
        for seed in (0, 1):
            runs.append(Run(path=tmp_path / f"{i}-{seed}.json", env=name, sampler=HOSTILE[-1 - i],
                            tree="opct", depth=1, seed=seed, reward_threshold=0.0, oracle_return=1.0,
                            test_return=0.5, selection_return=0.5, n_parameters=3,
                            wall_time={"fitting": 1.0, "evaluation": 1.0, "labelling": 1.0, "total": 3.0},
                            iteration_times=((0.1, 0.1, 0.1),), oracle={"algorithm": name}))
    sweep = Sweep(root=tmp_path, runs=runs, incomplete=[], problems=[(tmp_path / HOSTILE[2], HOSTILE[3])])
    grid = Grid(runs)
    text = build._markdown(sweep, grid, {r.env: None for r in runs}, {r.env: r.env for r in runs},
                           "figure2_test.png")
    # each env's heading is "### " and its escaped name: no raw "#" after the first three
    check_markdown_is_inert(text, re.compile(OUR_HEADINGS.pattern + r"|### ([^#\\]|\\.)*$"))


def test_an_oracle_path_in_a_summary_is_never_opened(tmp_path, monkeypatch):
    bomb = tmp_path / "elsewhere" / "oracle.pt"
    bomb.parent.mkdir()
    bomb.write_bytes(b"\0" * 1024)  # stands for a multi-GB file, a FIFO, another user's checkpoint
    opened = []
    import torchrl_trees.oracles as oracles

    real = oracles.load_oracle

    def spy(name_or_path, **kwargs):
        opened.append(str(name_or_path))
        if str(name_or_path) == "mountaincar":
            return real(name_or_path, **kwargs)
        raise AssertionError(f"the report opened {name_or_path}")

    monkeypatch.setattr(oracles, "load_oracle", spy)
    monkeypatch.setattr(oracles, "from_sb3", lambda path, **kw: opened.append(str(path)))
    sweep = tmp_path / "sweep"
    oracle = {"algorithm": "td3", "path": str(bomb)}
    for seed in (0, 1):
        write(sweep / "pendulum" / str(seed), summary(env="pendulum", seed=seed, reward_threshold=-200.0,
                                                     config={"oracle": oracle}))
        write(sweep / "pendulum-sb3" / str(seed), summary(env="cartpole", seed=seed, reward_threshold=475.0,
                                                         oracle_parameters=1234,
                                                         config={"oracle": {"algorithm": "sb3", "path": str(bomb)}}))
        write(sweep / "mountaincar" / str(seed), summary(seed=seed))  # the shipped oracle: counted
    text = write_report(sweep, tmp_path / "out").read_text()
    assert str(bomb) not in opened and opened == ["mountaincar"]
    table4 = text.split("## Table 4", 1)[1].split("## Settings", 1)[0]
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[1:-1]]
            for line in table4.splitlines() if line.startswith("| ") and not line.startswith("| env")}
    assert rows["pendulum"][2:4] == ["td3", "—"]  # the algorithm the summary says; no count
    assert rows["cartpole"][2:4] == ["sb3", "1234"]  # the count the summary records
    shipped = real("mountaincar")  # the shipped oracle: counted, its algorithm shown
    assert rows["mountaincar"][2:4] == [shipped.oracle_info["algorithm"], str(sum(p.numel() for p in shipped.parameters()))]


def test_out_of_bounds_summaries_are_skipped_with_a_warning(tmp_path, caplog):
    sweep = tmp_path / "sweep"
    write(sweep / "good", summary())
    nested = "[" * 10_000 + "]" * 10_000
    bad = {
        "depth_huge": (summary(depth=10**30), "'depth' must be an integer in 1..12"),
        "depth_zero": (summary(depth=0), "'depth' must be an integer in 1..12"),
        "depth_13": (summary(depth=13), "'depth' must be an integer in 1..12"),  # deeper than any tree
        "threshold_1e308": (summary(reward_threshold=1e308), "'reward_threshold' must be a finite number"),
        "seed_huge": (summary(seed=10**30), "'seed' must be an integer in"),
        "params_huge": (summary(n_parameters=10**20), "'n_parameters' must be an integer in 0.."),
        "oracle_params": (summary(oracle_parameters=-1), "'oracle_parameters' must be an integer in 0.."),
        "nested": (json.dumps(summary(config=None))[:-1] + f', "deep": {nested}}}', "nests deeper than 32"),
        "env_8mb": (summary(env="m" * 8_000_000), "more than the 4,194,304 bytes"),
        "env_1mb": (summary(env="m" * 1_000_000), "'env' must be a name matching"),
        "env_type": (summary(env=["mountaincar"]), "'env' must be a name matching"),
        "history_item": (summary(history=[{"fit_time": "1", "eval_time": 0, "label_time": 0}]),
                         "history[0]: 'fit_time' must be a finite number"),
        "not_utf8": (b'{"env": "\xff"}', "not UTF-8"),
    }
    for name, (content, _) in bad.items():
        path = sweep / name / "summary.json"
        path.parent.mkdir(parents=True)
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content if isinstance(content, str) else json.dumps(content))
    with caplog.at_level(logging.WARNING, logger="torchrl_trees.report"):
        text = write_report(sweep, tmp_path / "out").read_text()
    assert "Read **1 runs**" in text and f"skipped **{len(bad)} summaries**" in text
    warnings = [r.getMessage() for r in caplog.records if r.getMessage().startswith("skipped ")]
    for name, (_, reason) in bad.items():
        (line,) = [w for w in warnings if f"/{name}/summary.json" in w]
        assert reason in line, line
        assert len(line) < 1000  # the 1 MB name is not repeated
    assert len(text) < 100_000


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_a_fifo_summary_is_skipped_not_waited_on(tmp_path):
    sweep = tmp_path / "sweep"
    write(sweep / "good", summary())
    (sweep / "fifo").mkdir()
    os.mkfifo(sweep / "fifo" / "summary.json")  # opening it would block until a writer comes
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
    env = dict(os.environ, PYTHONPATH=path, PYTHONWARNINGS="ignore", OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, "-m", "torchrl_trees.report", str(sweep), "--out", str(tmp_path / "out")],
                          env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "not a regular file" in proc.stderr
    assert "Read **1 runs**" in (tmp_path / "out" / "report.md").read_text()


def test_fidelity_is_shown_beside_the_return_and_n_a_for_summaries_without_it(tmp_path):
    # an old summary (no fidelity field), two new ones (discrete accuracy; one seed on pendulum's R^2)
    write(tmp_path / "old", summary(seed=0))
    write(tmp_path / "new", summary(seed=1, fidelity={"accuracy": 0.9, "states": 300}))
    write(tmp_path / "new2", summary(seed=2, fidelity={"accuracy": 0.7, "states": 300}, depth=2))
    write(tmp_path / "pendulum", summary(env="pendulum", reward_threshold=-200.0,
                                         fidelity={"r2": -0.25, "mean_abs_action_error": 1.5, "states": 600}))
    write(tmp_path / "older", summary(seed=2, depth=3))
    text = write_report(tmp_path, tmp_path / "out").read_text()
    assert "skipped **0 summaries**" in text
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.strip("|").split("|")]
            for line in text.split("### mountaincar")[1].split("###")[0].splitlines() if line.startswith("| ")}
    header = rows.pop("depth")
    assert header == ["depth", "ITER+OPCT", "ITER+OPCT fidelity"]
    # depth 1: seeds 0 (none) and 1 (0.9) -> the one that has it, n=1 of the env's 3 seeds
    assert rows["1"][2] == "0.900 (n=1/3)" and rows["2"][2] == "0.700 (n=1/3)"
    assert rows["3"][2] == "n/a" and rows["3"][1] != "n/a"
    assert "| 1 | -106.00 | -0.250 |" in text.split("### pendulum")[1]  # R^2 for continuous actions
    for bad, reason in (("high", "'fidelity' must be an object"),
                        ({"accuracy": "high"}, "fidelity.'accuracy' must be a finite number"),
                        ({"r2": 1e13}, "fidelity.'r2' must be a finite number")):
        write(tmp_path / "bad", summary(seed=5, fidelity=bad))
        text = write_report(tmp_path, tmp_path / "out").read_text()
        assert "skipped **1 summaries**" in text and reason in text.split("## Skipped")[1], reason
