"""Progress of `vascfem mesh`: a spinner with elapsed time on a terminal, nothing in a pipe or with --json."""

import io
import re
import time

from rich.console import Console

from vascfem.app.mesh_command import _Progress


def _console(terminal: bool) -> tuple[Console, io.StringIO]:
    out = io.StringIO()
    return Console(file=out, force_terminal=terminal, color_system=None, width=80), out


def _plain(out: io.StringIO) -> str:
    """Return what was written, terminal control sequences removed."""
    return re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", out.getvalue())


def test_a_terminal_sees_each_stage_with_its_elapsed_time_while_it_runs():
    console, out = _console(terminal=True)
    progress = _Progress(quiet=False, console=console)
    progress.start("volume")
    time.sleep(1.3)
    progress.start("quadratic")
    progress.done()
    text = _plain(out)
    assert "volume" in text and "0:00:01" in text  # the spinner's elapsed-time column, live
    assert "✓ volume" in text and "✓ quadratic" in text
    seconds = float(text.split("✓ volume")[1].split(" s")[0])
    assert 1.2 < seconds < 5


def test_a_failed_stage_stops_the_spinner_without_a_done_line():
    console, out = _console(terminal=True)
    progress = _Progress(quiet=False, console=console)
    progress.start("volume")
    progress.stop()
    assert "✓" not in _plain(out) and progress.live is None


def test_nothing_extra_in_a_pipe_or_with_json():
    for terminal, quiet in ((False, False), (True, True)):
        console, out = _console(terminal)
        progress = _Progress(quiet=quiet, console=console)
        progress.start("volume")
        time.sleep(0.2)
        progress.done()
        assert out.getvalue() == ""
