"""`study report` figures (issue 12): integer count axes, simulator points, an empty study."""

from __future__ import annotations

import pytest
from study_helpers import drive, make_shci, simtune_main, write_config

from simtune.storage import Study
from simtune.storage.export import update_table
from simtune.storage.report import progress_figure, queries_figure

pytest.importorskip("matplotlib")


def _integers(values) -> bool:
    return all(float(v).is_integer() for v in values)


@pytest.fixture
def trials(tmp_path):
    with Study.create(tmp_path / "s.sqlite3", "s", make_shci(), budget=None) as study:
        drive(study, 12)
        return study.trials


def test_count_axes_have_integer_ticks(trials):
    progress = progress_figure(trials, "maximize").axes[0]
    assert _integers(progress.get_xticks())
    queries = queries_figure(update_table(trials)).axes[0]
    assert _integers(queries.get_xticks()) and _integers(queries.get_yticks())


def test_simulator_evaluations_appear_in_the_progress_plot(trials):
    n_sim = sum(t.source != "real" and t.state == "told" for t in trials)
    assert n_sim > 0
    [axes] = progress_figure(trials, "maximize").axes
    [line] = [line for line in axes.get_lines() if line.get_label().startswith("simulator")]
    assert len(line.get_xdata()) == n_sim
    assert line.get_label() == f"simulator ({n_sim})"


def test_an_empty_study_gets_a_sensible_report(tmp_path, capsys):
    path, config = tmp_path / "s.sqlite3", write_config(tmp_path, 3)
    created = simtune_main(capsys, "study", "create", "t", "--storage", path, "--config", config)
    assert created.returncode == 0
    out = tmp_path / "report"
    report = simtune_main(capsys, "study", "report", "t", "--storage", path, "--out", out)
    assert report.returncode == 0, report.stderr
    assert "Warning" not in report.stderr, report.stderr
    assert (out / "progress.png").stat().st_size > 0
    assert (out / "queries_per_update.png").stat().st_size > 0
    [axes] = progress_figure([], "maximize").axes
    assert [text.get_text() for text in axes.texts] == ["no told evaluations yet"]
    assert axes.get_legend() is None
    [axes] = queries_figure([]).axes
    assert [text.get_text() for text in axes.texts] == ["no queries yet"]
