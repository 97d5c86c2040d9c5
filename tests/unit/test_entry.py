"""The console scripts' entry (protocol.entry): Ctrl-C while a command line loads or runs is a quiet
exit 130, not the interpreter's traceback."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import pytest

from protocol.entry import INTERRUPTED, launch

REPO = Path(__file__).resolve().parents[2]


def write_module(directory: Path, name: str, source: str) -> None:
    (directory / f"{name}.py").write_text(textwrap.dedent(source))


def test_an_interrupt_while_the_command_line_imports_exits_130(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    write_module(tmp_path, "cli_interrupted_on_import", "raise KeyboardInterrupt\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(SystemExit) as exit_info:
        launch("cli_interrupted_on_import")
    assert exit_info.value.code == INTERRUPTED == 130


def test_an_interrupt_in_main_exits_130_and_a_finished_main_returns(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    write_module(
        tmp_path,
        "cli_two_ways",
        """
        ran = []

        def main():
            ran.append(True)
            if len(ran) == 2:
                raise KeyboardInterrupt
        """,
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    launch("cli_two_ways")
    with pytest.raises(SystemExit) as exit_info:
        launch("cli_two_ways")
    assert exit_info.value.code == 130


def test_other_errors_are_not_swallowed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    write_module(tmp_path, "cli_broken", "def main():\n    raise RuntimeError('broken')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(RuntimeError, match="broken"):
        launch("cli_broken")


@pytest.mark.io
def test_ctrl_c_during_a_slow_import_ends_the_process_quietly_with_130(tmp_path: Path) -> None:
    # The module says when it is importing, then takes its time: the signal lands mid-import
    # whatever the machine's speed.
    write_module(
        tmp_path,
        "cli_slow_import",
        """
        import sys, time
        print("importing", flush=True)
        time.sleep(30)

        def main():
            pass
        """,
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(REPO)])}
    process = subprocess.Popen(
        [sys.executable, "-c", "from protocol.entry import launch; launch('cli_slow_import')"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
        # A shell's background job ignores SIGINT; the test's child must not inherit that.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        assert process.stdout is not None
        assert process.stdout.readline() == "importing\n"
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=20)
    finally:
        process.kill()
        process.wait()
    assert process.returncode == 130
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr


def test_the_console_scripts_start_through_the_guarded_entry() -> None:
    scripts = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts == {
        "mission-planner": "mission_planner.__main__:main",
        "mission-sim": "sim.__main__:main",
    }


@pytest.mark.io
@pytest.mark.parametrize("package", ["mission_planner", "sim"])
def test_python_dash_m_runs_the_command_line(package: str) -> None:
    done = subprocess.run(
        [sys.executable, "-m", package, "--version"],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip()
