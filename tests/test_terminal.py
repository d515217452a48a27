"""What a run shows on the terminal: a progress bar on a TTY only (the task at hand, done of
total, time so far and an estimate), quiet otherwise or with --quiet; a compact summary within
100 columns (verdict counts per scene, the rows that differ from their prediction, where the
report is), the full tables only with --tables."""

from __future__ import annotations

import io

from cli_scenes import TINY

import sphverify as sv
from sphverify import progress, summary
from sphverify.cli import main
from sphverify.gate import load_expected

WRONG = """[[expect]]
scene = "tiny"
operator = "gradient"
treatment = "shepard"
region = "band"
norm = "linf"
verdict = "consistent"
order = 3.0
source = "deliberately wrong"
"""


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_the_bar_is_drawn_on_a_terminal_only():
    with progress.bar(stream=io.StringIO()) as update:
        assert update is None
    with progress.bar(quiet=True, stream=_Terminal()) as update:
        assert update is None
    screen = _Terminal()
    with progress.bar(stream=screen) as update:
        update(3, 12, "square-2d wendland-c4 discrete h=0.02")
    shown = screen.getvalue()
    assert "square-2d wendland-c4 discrete h=0.02" in shown and "3/12" in shown
    assert "eta" in shown


def test_progress_counts_every_task_and_names_the_one_at_hand(tmp_path):
    scene = sv.load_scene(_write(tmp_path, "tiny.toml", TINY))
    calls = []
    study = sv.run(scene, progress=lambda *a: calls.append(a))
    assert calls[-1][:2] == (study.n_tasks, study.n_tasks) and calls[-1][2] == ""
    assert [c[0] for c in calls] == sorted(c[0] for c in calls)      # never backwards
    assert calls[0] == (0, 3, "tiny wendland-c2 discrete h=0.08")
    assert any(c[2].endswith("(companion)") for c in calls)


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_the_summary_fits_100_columns_and_names_what_differs(tmp_path):
    scene = sv.load_scene(_write(tmp_path, "tiny.toml", TINY))
    study = sv.run(scene)
    exps = load_expected(_write(tmp_path, "e.toml", WRONG))
    text = summary.lines(study, "somewhere", exps)
    assert all(len(line) <= summary.WIDTH for line in text)
    assert text[0].startswith("tiny: 8 headline rows: ")
    differs = [line for line in text if "differs from its prediction" in line]
    assert len(differs) == 1 and "gradient/corrected shepard band" in differs[0]
    assert "expected consistent" in " ".join(text)
    assert text[-1] == f"{study.n_tasks} tasks, 13 rows, 0 not ok; report: somewhere/report.md"
    assert not any("differs" in line for line in summary.lines(study, "x", []))


def test_tables_only_when_asked(tmp_path, capsys):
    scene = str(_write(tmp_path, "tiny.toml", TINY))
    assert main(["run", scene, "--out", str(tmp_path / "o"), "--executor", "serial",
                 "--no-figures", "--no-cache"]) == 0
    short = capsys.readouterr().out
    assert "|" not in short and max(len(line) for line in short.splitlines()) <= 100
    assert main(["run", scene, "--out", str(tmp_path / "o"), "--executor", "serial",
                 "--no-figures", "--no-cache", "--tables"]) == 0
    full = capsys.readouterr().out
    assert "| truncation" in full and full.endswith(short)
