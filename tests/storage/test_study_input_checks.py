"""The low-severity findings of issue 12, one test each: clean refusals, nothing written."""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
from study_helpers import cli_env, drive, make_hci, simtune_main, write_config

from simtune.errors import ReplayError
from simtune.storage import Study, StudyConfigError
from simtune.storage.config import load_study_config


def file_bytes(path: Path) -> tuple[bytes, bytes]:
    wal = Path(f"{path}-wal")
    return path.read_bytes(), wal.read_bytes() if wal.exists() else b""


@pytest.fixture
def cli(capsys):
    """`simtune ARGS` in this process: these tests check refusals and messages."""
    return lambda *args: simtune_main(capsys, *args)


@pytest.fixture
def asked(tmp_path, cli):
    """A CLI-created study with query 0 asked."""
    path, config = tmp_path / "s.sqlite3", write_config(tmp_path, 3)
    assert cli("study", "create", "t", "--storage", path, "--config", config).returncode == 0
    assert cli("study", "ask", "t", "--storage", path).returncode == 0
    return path


@pytest.mark.parametrize("option", ["--budget", "--seed"])
def test_a_huge_budget_or_seed_is_refused_cleanly_and_creates_no_store(tmp_path, option, cli):
    path, config = tmp_path / "s.sqlite3", write_config(tmp_path, 3)
    created = cli(
        "study", "create", "t", "--storage", path, "--config", config, option, str(10**20)
    )
    assert created.returncode == 1
    assert "Traceback" not in created.stderr
    assert "must be an integer from 0 to 9223372036854775807" in created.stderr
    assert not path.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["0", "0.5", "--theta", "[true, false]"], "--theta must be a JSON list of numbers"),
        (["0", "1_0"], "VALUE must be a decimal number"),
        (["0", "1e1_0"], "VALUE must be a decimal number"),
        (["0", "0x10"], "must be a real number, got '0x10'"),
        (["0", "--failed", ""], "--failed needs a reason"),
        (["0", "--failed", "   "], "--failed needs a reason"),
        (["0", "0.5", "--theta", f"[{'9' * 400}, 0.5]"], "--theta holds an integer too large"),
    ],
)
def test_sloppy_tell_input_is_refused_without_writing(asked, args, message, cli):
    before = file_bytes(asked)
    told = cli("study", "tell", "t", *args, "--storage", asked)
    assert told.returncode == 1
    assert message in told.stderr
    assert file_bytes(asked) == before


def test_plain_decimal_values_are_still_accepted(asked, cli):
    told = cli("study", "tell", "t", "0", "--value=-.5e-1", "--storage", asked)
    assert told.returncode == 0, told.stderr
    assert "= -0.05" in told.stdout


def test_bounds_lists_must_have_one_entry_per_parameter(tmp_path):
    config = tmp_path / "c.toml"
    config.write_text(
        '[study]\nmethod = "hci-gibo"\nbudget = 3\nx0 = [0.5, 0.5]\n'
        "bounds = [[0.0], [1.0]]\n[optimizer]\nlengthscale = 0.3\n"
    )
    with pytest.raises(StudyConfigError, match=r"lower bound \[0.0\] has 1 entries but x0 has 2"):
        load_study_config(config)
    config.write_text(config.read_text().replace("[[0.0], [1.0]]", "[0.0, 1.0]"))
    assert load_study_config(config).config["bounds"] == [0.0, 1.0]  # numbers still broadcast


def test_a_missing_setting_names_the_chosen_method(tmp_path):
    config = tmp_path / "c.toml"
    config.write_text(
        '[study]\nmethod = "s-hci-gibo"\nbudget = 3\nx0 = [0.5, 0.5]\n[optimizer]\neta = 0.2\n'
        "sim_lengthscale = 0.3\nsim_outputscale = 0.05\n"
    )
    with pytest.raises(StudyConfigError) as raised:
        load_study_config(config).build()
    message = str(raised.value)
    assert "'s-hci-gibo'" in message and "lengthscale" in message
    assert "__init__" not in message, message


def test_a_device_is_not_blamed_on_the_disk(cli):
    status = cli("study", "status", "t", "--storage", "/dev/null")
    assert status.returncode == 1
    assert "/dev/null is not a regular file" in status.stderr
    assert "disk" not in status.stderr


def test_a_closed_pipe_ends_status_quietly(asked):
    # A process of its own: the closed pipe is the process's standard output.
    process = subprocess.Popen(
        [sys.executable, "-m", "simtune", "study", "status", "t", "--storage", str(asked)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=cli_env(),
    )
    process.stdout.close()  # like `| head -0`: the reader is gone before anything is printed
    stderr = process.stderr.read().decode()
    process.wait(timeout=120)
    assert "Broken pipe" not in stderr and "Traceback" not in stderr, stderr


def test_a_replay_error_is_one_short_line_that_does_not_blame_the_file(tmp_path):
    path = tmp_path / "s.sqlite3"
    with Study.create(path, "s", make_hci(), budget=6) as study:
        drive(study, 3)
    # What an older simtune let through: a told 1e308.
    connection = sqlite3.connect(path)
    with connection:
        connection.execute("UPDATE events SET value = 1e308 WHERE kind = 'tell' AND seq = 4")
    connection.close()
    with pytest.raises(ReplayError) as raised:
        Study.load(path, "s")
    message = str(raised.value)
    assert "\n" not in message and len(message) < 700, message
    assert "edited" not in message and "modified" not in message
    assert "the optimizer itself failed" in message and "study undo" in message


@pytest.mark.skipif(
    hasattr(os, "geteuid") and os.geteuid() == 0, reason="root ignores file permissions"
)
def test_a_study_in_a_read_only_folder_can_be_read(tmp_path, cli):
    folder = tmp_path / "archive"
    folder.mkdir()
    path = folder / "s.sqlite3"
    with Study.create(path, "s", make_hci(), budget=4) as study:
        drive(study, 2)
    path.chmod(0o444)
    folder.chmod(0o555)
    try:
        before = file_bytes(path)
        status = cli("study", "status", "s", "--storage", path, "--json")
        assert status.returncode == 0, status.stderr
        told = cli("study", "tell", "s", "2", "0.5", "--storage", path)
        assert told.returncode == 1 and "opened read-only; nothing was written" in told.stderr
        assert file_bytes(path) == before
    finally:
        folder.chmod(0o755)
        path.chmod(0o644)


def _config_with(tmp_path: Path, replace: str, by: str) -> Path:
    path = write_config(tmp_path, 3)
    text = path.read_text()
    assert replace in text
    changed = tmp_path / "changed.toml"
    changed.write_text(text.replace(replace, by))
    return changed


@pytest.mark.parametrize(
    ("replace", "by", "message"),
    [
        ("x0 = [0.5, 0.5]\nbounds = [[0.0, 0.0], [1.0, 1.0]]", "x0 = [1e308, 0.5]",
         "x0 has entries beyond +-1e+100 at indices [0]"),
        ("bounds = [[0.0, 0.0], [1.0, 1.0]]", "bounds = [[0.0, 0.0], [1.0, 1e200]]",
         "upper bound has entries beyond +-1e+100 at indices [1]"),
        ("dimension = 2\nx0 = [0.5, 0.5]", "dimension = 100000000\nx0 = 0.5",
         "dimension must be an integer from 1 to 10000, got 100000000"),
        ("x0 = [0.5, 0.5]", f"x0 = [{'9' * 400}, 0.5]",
         "x0 holds the integer 99999999999999999999... (400 digits)"),
    ],
    ids=["x0-1e308", "bound-1e200", "dimension-1e8", "x0-400-digits"],
)  # fmt: skip
def test_create_refuses_a_study_whose_every_tell_would_be_refused(
    tmp_path, replace, by, message, cli
):
    """Issue 29: `create` applies the limits `tell` applies (a study whose x0 or bounds lie
    beyond them used to be created, then refused every tell), without a traceback."""
    path, config = tmp_path / "s.sqlite3", _config_with(tmp_path, replace, by)
    created = cli("study", "create", "t", "--storage", path, "--config", config)
    assert created.returncode == 1
    assert message in created.stderr and "Traceback" not in created.stderr
    assert not path.exists()


def test_verify_steps_are_bounded(asked, cli):
    for steps in ("99999999999999999999", "1001", "-1", "2.5"):
        verified = cli("study", "verify", "t", "--storage", asked, "--steps", steps)
        assert verified.returncode == 2
        assert "--steps: must be an integer from 0 to 1000" in verified.stderr
    from simtune.storage.verify import verify

    with pytest.raises(ValueError, match="steps must be an integer from 0 to 1000"):
        verify(asked, "t", steps=10**20)
