"""Progress reporting from the engine to whoever runs it (CLI, Blender operator, tests).

Stages call ``progress.update(stage, done, total)``; a sink decides what to do with it. The
sink's ``cancelled`` flag is polled by long loops, which raise :class:`CancelledError`.
"""
from __future__ import annotations

import json
import sys
import threading
import time
from dataclasses import dataclass, field

from .errors import CancelledError


@dataclass
class Progress:
    """Base sink: remembers the latest state and can be cancelled from another thread."""

    stage: str = ""
    done: float = 0.0
    total: float = 0.0
    message: str = ""
    started: float = field(default_factory=time.monotonic)
    _cancel: threading.Event = field(default_factory=threading.Event, repr=False)
    _stage_started: float = field(default_factory=time.monotonic, repr=False)
    # wall seconds from each stage's first update to its last (summed when a stage comes back)
    stage_seconds: dict = field(default_factory=dict, repr=False)
    _seen_at: float = field(default_factory=time.monotonic, repr=False)

    def update(self, stage: str, done: float = 0.0, total: float = 0.0, message: str = "") -> None:
        """Record progress of ``stage``; raise CancelledError if a cancel was requested."""
        now = time.monotonic()
        if stage != self.stage:
            self._stage_started = now
        self.stage_seconds[stage] = self.stage_seconds.get(stage, 0.0) + (now - self._seen_at)
        self._seen_at = now
        self.stage, self.done, self.total, self.message = stage, float(done), float(total), message
        self.emit()
        self.check_cancelled()

    def emit(self) -> None:
        """Hook for subclasses: publish the current state."""

    @property
    def fraction(self) -> float:
        return min(1.0, self.done / self.total) if self.total > 0 else 0.0

    @property
    def eta_seconds(self) -> float | None:
        """Seconds left in the current stage, from its rate so far (None when unknown)."""
        if self.total <= 0 or self.done <= 0:
            return None
        elapsed = time.monotonic() - self._stage_started
        return elapsed * (self.total - self.done) / self.done

    def cancel(self) -> None:
        self._cancel.set()

    @property
    def cancelled(self) -> bool:
        return self._cancel.is_set()

    def check_cancelled(self) -> None:
        if self._cancel.is_set():
            raise CancelledError("cancelled by the user")


class NullProgress(Progress):
    """Sink that records nothing beyond the latest state."""


class JsonLinesProgress(Progress):
    """Sink that writes one JSON object per update to a stream (the CLI's ``--progress json``)."""

    def __init__(self, stream=None, min_interval: float = 0.1):
        super().__init__()
        self.stream = stream or sys.stderr
        self.min_interval = min_interval
        self._last = 0.0
        self._last_stage = None

    def emit(self) -> None:
        now = time.monotonic()
        if self.stage == self._last_stage and now - self._last < self.min_interval and self.done < self.total:
            return
        self._last, self._last_stage = now, self.stage
        eta = self.eta_seconds
        self.stream.write(json.dumps({"stage": self.stage, "done": self.done, "total": self.total,
                                      "message": self.message,
                                      "eta": None if eta is None else round(eta, 1)}) + "\n")
        self.stream.flush()


class TerminalProgress(Progress):
    """One progress bar per stage on a terminal (tqdm): the stage, done of total, the rate and the
    time left; a finished stage's bar stays as a line of its own. Updates may come from any thread."""

    def __init__(self, stream=None):
        super().__init__()
        self.stream = stream or sys.stderr
        self._bar = None
        self._bar_stage = None
        self._lock = threading.Lock()

    MIN_TOTAL = 10  # stages of fewer steps (a handful of people, the world's three steps) get no bar
    FRAME_STAGES = ("track people", "camera", "find hands", "follow person")  # they count frames

    def emit(self) -> None:
        if self.total < self.MIN_TOTAL:
            return
        with self._lock:
            if self._bar is None or self._bar_stage != self.stage:
                self._close_bar()
                from tqdm import tqdm   # only when a bar is drawn: scripts and the add-on never import it

                self._bar = tqdm(total=int(round(self.total)), desc=self.stage,
                                 unit="frame" if self.stage in self.FRAME_STAGES else "step", file=self.stream,
                                 dynamic_ncols=True, mininterval=0.2, leave=True,
                                 bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} {unit}s "
                                            "[{elapsed}<{remaining}, {rate_fmt}]")
                self._bar_stage = self.stage
            bar, done, total = self._bar, int(round(self.done)), int(round(self.total))
            if bar.total != total:
                bar.total = total
            if done >= bar.n:
                bar.update(done - bar.n)
            else:  # a stage that counts again from the start (e.g. one pass per person)
                bar.reset(total=total)
                bar.update(done)
            if self.total and self.done >= self.total:
                self._close_bar()

    def _close_bar(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
            self._bar_stage = None

    def close(self) -> None:
        with self._lock:
            self._close_bar()


def stage_times(progress: Progress | None) -> str:
    """``"track people 8.7 s, solve 2.6 s, …"``: the wall time of each stage a sink saw, in order."""
    if progress is None or not progress.stage_seconds:
        return ""
    return ", ".join(f"{name} {seconds:.1f} s" for name, seconds in progress.stage_seconds.items() if seconds >= 0.05)


def ensure(progress: Progress | None) -> Progress:
    """Return ``progress`` or a NullProgress when None was given."""
    return progress if progress is not None else NullProgress()


def read_line(line: str) -> tuple[str, object]:
    """What one stderr line of ``python -m wham_blender … --progress json`` is:

    ``("progress", {"stage", "done", "total", …})``, ``("error_event", {...})`` (the JSON twin of
    the ``error:`` line), ``("error", reason)`` for the CLI's ``error: <reason>`` line, ``("text",
    line)`` for anything else (library warnings), or ``("", "")`` for a blank line."""
    line = line.strip()
    if not line:
        return "", ""
    if line.startswith("{"):
        try:
            msg = json.loads(line)
        except ValueError:
            msg = None
        if isinstance(msg, dict) and "stage" in msg:
            return "progress", msg
        if isinstance(msg, dict) and msg.get("event") == "error":
            return "error_event", msg
    if line.startswith("error: "):
        return "error", line.removeprefix("error: ")
    return "text", line
