"""Run and sweep directories whose JSON files are hostile: bounded reads, clear errors, no crash."""

import json
import logging

import pytest

from torchrl_trees.experiment import RunDir, RunDirectoryError
from torchrl_trees.experiment.sweeps import JOBS_FILE, PROGRESS_FILE, SweepProgress

NESTED = "[" * 10_000 + "]" * 10_000


@pytest.mark.parametrize(("content", "message"), [
    ('{"config_hash": "aaaa0000", "deep": ' + NESTED + "}", "nests deeper than 32 levels"),
    (json.dumps({"config_hash": "aaaa0000", "pad": "x" * (5 << 20)}), "more than the 4,194,304 bytes"),
    ("[1, 2, 3]", "must be a JSON object, got a JSON array of 3 entries"),
    ('{"config_hash": ', "is not JSON: Expecting value"),
])
def test_a_hostile_summary_is_a_clear_error_and_is_kept(tmp_path, content, message):
    (tmp_path / "summary.json").write_text(content)
    with pytest.raises(ValueError, match=message) as err:
        RunDir(tmp_path).read_summary()
    assert str(tmp_path / "summary.json") in str(err.value) and len(str(err.value)) < 1000
    with pytest.raises(RunDirectoryError, match=message) as err:
        with RunDir(tmp_path).claim("aaaa0000"):
            pytest.fail("claimed a directory whose summary cannot be read")
    assert "is not a readable summary" in str(err.value) and "remove it to redo the run" in str(err.value)
    assert len(str(err.value)) < 1000
    assert (tmp_path / "summary.json").read_text() == content  # never removed or overwritten


def test_another_configs_long_hash_is_cut_in_the_message(tmp_path):
    (tmp_path / "summary.json").write_text(json.dumps({"config_hash": "f" * 1_000_000}))
    with pytest.raises(RunDirectoryError, match="another config") as err, RunDir(tmp_path).claim("aaaa0000"):
        pytest.fail("claimed another config's run")
    assert len(str(err.value)) < 1000


@pytest.mark.parametrize("content", [
    '{"total": 8, "deep": ' + NESTED + "}",
    "[1, 2]",
    '{"total": "8", "started": "yesterday"}',
    '{"total": 1e400, "started": 1e400}',
    '{"total": 100000000000000000000, "started": true}',
    json.dumps({"total": 8, "pad": "x" * (2 << 20)}),
])
def test_a_hostile_progress_file_is_ignored_with_a_warning(tmp_path, caplog, content):
    (tmp_path / PROGRESS_FILE).write_text(content)
    (tmp_path / JOBS_FILE).write_text("")
    with caplog.at_level(logging.WARNING, logger="torchrl_trees.experiment.sweeps"):
        line = SweepProgress(total=3).update(tmp_path)
    assert line.startswith("0/3 runs done") and str(tmp_path / PROGRESS_FILE) in caplog.text
    state = json.loads((tmp_path / PROGRESS_FILE).read_text())  # rewritten sane
    assert state["total"] == 3 and state["done"] == 0 and "pad" not in state and "deep" not in state


def test_an_oversized_job_list_is_not_read(tmp_path, caplog):
    with open(tmp_path / JOBS_FILE, "wb") as f:
        f.truncate(65 << 20)  # sparse: 65 MiB that take no disk
    with caplog.at_level(logging.WARNING, logger="torchrl_trees.experiment.sweeps"):
        line = SweepProgress(total=3).update(tmp_path)
    assert line.startswith("0/3 runs done") and "more than the 67,108,864 bytes" in caplog.text
