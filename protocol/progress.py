"""rich's progress bar, silent when it is disabled.

rich before 14.3 printed an empty line when a disabled ``Progress`` stopped on a console that is
not interactive, though its start had shown nothing. In a pipe or a log, where the commands'
bars are disabled, the Monte Carlo studies then printed an empty line on stdout before their
result (the bar's console, rich's default, is stdout's) and the sweep one on stderr after its
messages. :class:`Progress` stops as rich 14.3 does, and ``pyproject.toml`` still allows 13.7.

References
----------
README.md, "Quick start" (the lowest versions); rich pull request 3905, "Don't output extraneous
blank line when progress display is disabled".
"""

from __future__ import annotations

import rich.progress

__all__ = ["Progress"]


class Progress(rich.progress.Progress):
    """A ``rich.progress.Progress`` whose stop, like its start, does nothing when disabled."""

    def stop(self) -> None:
        if not self.disable:
            super().stop()
