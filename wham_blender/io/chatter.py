"""Keep third-party chatter out of a terminal: MediaPipe, TFLite, absl and glog lines, and what
Blender and its FBX / glTF exporters print while the bake writes files.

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
# Blender (bpy 5.0) while the bake saves and exports: the glTF exporter's log ("08:14:36 | INFO: …",
# its warnings too: they concern Blender's scene, not the user's choices), CLOG lines
# ("00:00.482  blend            | Read blend: …"), the FBX exporter's start and end lines, "Info:
# Saved copy as …" and the glTF add-on's Draco notice. Errors are left through.
_BLENDER_LOG = re.compile(rb"^(\d\d:\d\d:\d\d \| (INFO|WARNING): |\d\d:\d\d\.\d{3}\s+[\w.]+\s+\| |"
                          rb"FBX export starting\.\.\. |export finished in [\d.]+ sec\.$|Info: Saved |"
                          rb"INFO Draco mesh compression is available)")


def is_chatter(line: bytes) -> bool:
    """True for a line written by MediaPipe's / TFLite's native logging or by Blender's exporters
    and file I/O (bytes, no newline)."""
    return bool(_NATIVE_LOG.match(line) or _BLENDER_LOG.match(line)) or line.startswith(_KNOWN)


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
        after_chatter, held = False, 0
        try:
            while True:
                ready, _, _ = select.select([read_end], [], [], self.PARTIAL_WAIT_S if pending else None)
                if not ready:  # a partial line and nothing more for a while: pass it on
                    self._write(target, b"\n" * held + pending)
                    pending, held = b"", 0
                    continue
                chunk = os.read(read_end, 65536)
                if not chunk:
                    break
                pending += chunk
                *lines, pending = pending.split(b"\n")
                out = []
                for line in lines:
                    kept = self._strip(line)
                    # Blender's exporters wrap their lines in blank ones: a blank line next to
                    # chatter goes with it (one is held until the next line says which it is)
                    if kept == b"":
                        if after_chatter:
                            self.dropped += 1
                        else:
                            held += 1
                        continue
                    if kept is None:
                        self.dropped += held
                    else:
                        out.append(b"\n" * held + kept + b"\n")
                    held, after_chatter = 0, kept is None
                if out:
                    self._write(target, b"".join(out))
            rest = self._strip(pending) if pending else None
            if held or rest is not None:
                self._write(target, b"\n" * held + (rest or b""))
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
