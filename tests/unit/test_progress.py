"""A progress bar off a terminal is disabled and prints nothing, not even when it stops.

rich before 14.3 printed an empty line as a disabled bar stopped on a console that is not
interactive: on stdout before a Monte Carlo study's result in a pipe (protocol/progress.py; the
sweep's bar, on stderr, is tests/unit/test_sweep_engine.py's).
"""

from __future__ import annotations

from protocol.console import task_progress


def test_a_study_in_a_pipe_prints_no_progress_nor_an_empty_line(capsys):
    with task_progress() as progress:  # stdout and stderr are pytest's pipes: no terminal
        task = progress.add_task("12 formations x 200 runs", total=12)
        progress.advance(task, 12)
    assert progress.disable
    assert capsys.readouterr() == ("", "")
