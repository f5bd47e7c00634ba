"""The live display of a run: elapsed time, frame rate, lost frames, crank speed, voltage.

``LiveDisplay`` is the ``on_status`` callback of rig.acquire.acquire. It draws with
rich (which typer brings) only when stdout is a terminal, and only when called (four
times a second, from the acquisition loop: no thread of its own, nothing to slow the
reading of the port); otherwise it is silent.
"""
from __future__ import annotations

import sys

from rig.acquire import RunStatus


class LiveDisplay:
    """A one-panel rich display, redrawn on each call; a no-op when stdout is not a terminal."""

    def __init__(self, enabled: bool | None = None, title: str = "rig acquire"):
        self.enabled = sys.stdout.isatty() if enabled is None else enabled
        self.title = title
        self._live = None

    def __enter__(self) -> LiveDisplay:
        if self.enabled:
            from rich.live import Live

            self._live = Live(auto_refresh=False, transient=False)
            self._live.start()
        return self

    def __exit__(self, *exc) -> None:
        if self._live is not None:
            self._live.stop()
            self._live = None

    def __call__(self, s: RunStatus) -> None:
        if self._live is not None:
            self._live.update(render(s, self.title), refresh=True)


def render(s: RunStatus, title: str = "rig acquire"):
    """The panel for one status (a rich renderable)."""
    from rich.panel import Panel
    from rich.progress_bar import ProgressBar
    from rich.table import Table

    grid = Table.grid(padding=(0, 2))
    grid.add_column(justify="right", style="bold")
    grid.add_column()
    grid.add_row("elapsed", f"{s.elapsed_s:7.1f} s of {s.end_s:.1f} s ({s.phase})")
    grid.add_row("", ProgressBar(total=max(s.end_s, 1e-9), completed=min(s.elapsed_s, s.end_s), width=40))
    grid.add_row("frames", f"{s.frames:,}  at {s.frame_rate_hz:,.0f} /s")
    lost = f"{s.lost_frames:,} lost, {s.crc_failures:,} CRC failures"
    grid.add_row("lost", f"[red]{lost}[/red]" if s.lost_frames else lost)
    grid.add_row("crank", f"{s.crank_speed_rad_s:+7.2f} rad/s")
    grid.add_row("voltage", f"{s.voltage_V:+7.3f} V")
    return Panel(grid, title=title, expand=False)
