"""Keep third-party native chatter out of a terminal: MediaPipe, TFLite, absl and glog lines.

MediaPipe's graphs write their warnings straight to file descriptor 2 from C++ ("Feedback manager
requires a model with a single signature inference", "Created TensorFlow Lite XNNPACK delegate",
"All log messages before absl::InitializeLog() ..."): thousands of lines on a crowded clip, and
neither ``GLOG_minloglevel`` nor ``TF_CPP_MIN_LOG_LEVEL`` reaches them (measured with mediapipe
0.10.21). :class:`QuietNative` puts a pipe in front of the process's stdout and stderr
descriptors while a command runs; a thread passes every line through to where it was going except
those that :func:`is_chatter` recognises, and forwards a partial line (a prompt, a progress bar's
``\\r`` update) after a short wait, so nothing of ours is held back. ``--verbose`` leaves the
descriptors alone.
"""
from __future__ import annotations

import os
import re
import select
import sys
import threading

# glog / absl line prefix: severity letter, MMDD (absl's is 0000 before InitializeLog), time,
# thread id, file.cc:line]
_NATIVE_LOG = re.compile(rb"^[IWEF]\d{4} \d\d:\d\d:\d+\.\d+\s+\d+ [\w./-]+:\d+\] ")
_KNOWN = (b"INFO: Created TensorFlow Lite", b"WARNING: All log messages before absl::InitializeLog()",
          b"INFO: Initialized TensorFlow Lite runtime")


def is_chatter(line: bytes) -> bool:
    """True for a line written by MediaPipe's / TFLite's native logging (bytes, no newline)."""
    return bool(_NATIVE_LOG.match(line)) or line.startswith(_KNOWN)


class QuietNative:
    """Filter native chatter out of file descriptors 1 and 2 while the ``with`` block runs."""

    PARTIAL_WAIT_S = 0.05

    def __init__(self, fds=(1, 2)):
        self.fds = tuple(fds)
        self.dropped = 0
        self._saved: dict[int, int] = {}
        self._threads: list[threading.Thread] = []

    def __enter__(self):
        for fd in self.fds:
            try:
                os.fstat(fd)
            except OSError:
                continue
            read_end, write_end = os.pipe()
            self._flush()
            self._saved[fd] = os.dup(fd)
            os.dup2(write_end, fd)
            os.close(write_end)
            thread = threading.Thread(target=self._pump, args=(read_end, self._saved[fd]),
                                      name=f"wham-quiet-{fd}", daemon=True)
            thread.start()
            self._threads.append(thread)
        return self

    def __exit__(self, *exc):
        self._flush()
        for fd, saved in self._saved.items():
            os.dup2(saved, fd)  # the pipe's last writer is gone: its thread drains it and ends
        for thread in self._threads:
            thread.join(timeout=5.0)
        for saved in self._saved.values():
            os.close(saved)
        self._saved.clear()
        self._threads.clear()
        return False

    @staticmethod
    def _flush():
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass

    def _pump(self, read_end: int, target: int) -> None:
        pending = b""
        try:
            while True:
                ready, _, _ = select.select([read_end], [], [], self.PARTIAL_WAIT_S if pending else None)
                if not ready:  # a partial line and nothing more for a while: pass it on
                    self._write(target, pending)
                    pending = b""
                    continue
                chunk = os.read(read_end, 65536)
                if not chunk:
                    break
                pending += chunk
                *lines, pending = pending.split(b"\n")
                out = []
                for line in lines:
                    kept = self._strip(line)
                    if kept is not None:
                        out.append(kept + b"\n")
                if out:
                    self._write(target, b"".join(out))
            rest = self._strip(pending) if pending else None
            if rest is not None:
                self._write(target, rest)
        finally:
            os.close(read_end)

    def _strip(self, line: bytes) -> bytes | None:
        """``line`` without its chatter; None when nothing else is left. A progress bar redraws
        itself with ``\\r`` and no newline, so a native line written meanwhile ends up after a
        ``\\r`` segment of the bar's: each ``\\r`` segment is judged on its own."""
        parts = line.split(b"\r")
        kept = []
        for part in parts:
            if is_chatter(part):
                self.dropped += 1
            else:
                kept.append(part)
        if len(kept) == len(parts):
            return line
        return b"\r".join(kept) if any(kept) else None

    @staticmethod
    def _write(fd: int, data: bytes) -> None:
        while data:
            try:
                data = data[os.write(fd, data):]
            except OSError:
                return
