"""Reading Biovision Hierarchy (BVH) motion files and running their forward kinematics.

A BVH file has a HIERARCHY part (nested ``ROOT``/``JOINT`` blocks with an ``OFFSET`` from the
parent and a ``CHANNELS`` list, ``End Site`` leaves) and a MOTION part (``Frames:``,
``Frame Time:``, then one line of channel values per frame).  Rotation channels are Euler angles
in degrees, applied in the order they are listed (``Zrotation Yrotation Xrotation`` means
R = Rz · Ry · Rx acting on column vectors in the parent frame); position channels replace the
joint's offset.

:func:`read_bvh` keeps the file's own axes; offsets are converted to metres by ``scale``
(BVH files of the CMU conversion are in centimetres, the default).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import InputError, MissingAssetError

_ROTATION_CHANNELS = {"Xrotation": "X", "Yrotation": "Y", "Zrotation": "Z"}
_POSITION_CHANNELS = {"Xposition": 0, "Yposition": 1, "Zposition": 2}


@dataclass(frozen=True)
class BvhClip:
    """One parsed BVH file (file axes, metres).

    Attributes:
        names: (J,) joint names in file order (End Sites are not joints).
        parents: (J,) parent index per joint, -1 for the root.
        offsets: (J, 3) offset of each joint from its parent, metres, in the parent's frame.
        channels: per joint, the tuple of its channel names in file order.
        frames: (N, C) channel values per frame (degrees for rotations, file units for
            positions, exactly as stored).
        frame_time: seconds per frame.
        end_sites: (J, 3) End Site offset of each joint in metres, NaN where it has none.
        scale: factor from file units to metres that was applied to offsets.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    frames: np.ndarray
    frame_time: float
    end_sites: np.ndarray
    scale: float = 0.01

    @property
    def n_frames(self) -> int:
        return int(self.frames.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def index(self, name: str) -> int:
        """Index of joint ``name``; InputError when the file has no such joint."""
        try:
            return self.names.index(name)
        except ValueError:
            raise InputError(f"BVH has no joint named '{name}'") from None

    def channel_offsets(self) -> np.ndarray:
        """(J,) index of each joint's first channel in a frame row."""
        counts = np.array([len(c) for c in self.channels])
        return np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(int)


def _tokens(text: str):
    """Yield (token, line number) pairs of the whole file."""
    for lineno, line in enumerate(text.splitlines(), start=1):
        for tok in line.split():
            yield tok, lineno


class _Reader:
    def __init__(self, text: str, path: str):
        self._toks = list(_tokens(text))
        self._i = 0
        self.path = path

    def error(self, message: str, lineno: int | None = None) -> InputError:
        if lineno is None:
            lineno = self._toks[min(self._i, len(self._toks) - 1)][1] if self._toks else 1
        return InputError(f"{self.path}, line {lineno}: {message}")

    def next(self, what: str) -> tuple[str, int]:
        if self._i >= len(self._toks):
            last = self._toks[-1][1] if self._toks else 1
            raise self.error(f"unexpected end of file, expected {what}", last)
        tok = self._toks[self._i]
        self._i += 1
        return tok

    def expect(self, word: str) -> int:
        tok, line = self.next(f"'{word}'")
        if tok != word:
            raise self.error(f"expected '{word}', found '{tok}'", line)
        return line

    def number(self, what: str) -> float:
        tok, line = self.next(what)
        try:
            return float(tok)
        except ValueError:
            raise self.error(f"expected a number for {what}, found '{tok}'", line) from None

    def peek(self) -> str | None:
        return self._toks[self._i][0] if self._i < len(self._toks) else None


def _parse_joint(r: _Reader, name: str, parent: int, out: dict) -> None:
    """Parse one joint block after its name (``{ OFFSET ... CHANNELS ... children }``)."""
    index = len(out["names"])
    out["names"].append(name)
    out["parents"].append(parent)
    out["end_sites"].append([np.nan] * 3)
    r.expect("{")
    r.expect("OFFSET")
    out["offsets"].append([r.number(f"the OFFSET of {name}") for _ in range(3)])
    r.expect("CHANNELS")
    count_tok, line = r.next("the channel count")
    if not count_tok.isdigit():
        raise r.error(f"expected a channel count for {name}, found '{count_tok}'", line)
    chans = []
    for _ in range(int(count_tok)):
        ch, line = r.next("a channel name")
        if ch not in _ROTATION_CHANNELS and ch not in _POSITION_CHANNELS:
            raise r.error(f"unknown channel '{ch}' in joint {name}", line)
        chans.append(ch)
    out["channels"].append(tuple(chans))
    while True:
        tok, line = r.next("'JOINT', 'End Site' or '}'")
        if tok == "}":
            return
        if tok == "JOINT":
            child, _ = r.next("a joint name")
            _parse_joint(r, child, index, out)
        elif tok == "End":
            r.expect("Site")
            r.expect("{")
            r.expect("OFFSET")
            out["end_sites"][index] = [r.number(f"the End Site OFFSET of {name}") for _ in range(3)]
            r.expect("}")
        else:
            raise r.error(f"expected 'JOINT', 'End Site' or '}}' in joint {name}, found '{tok}'", line)


def read_bvh(path: str | Path, scale: float = 0.01) -> BvhClip:
    """Parse a BVH file.

    Args:
        path: the .bvh file.
        scale: file units → metres for offsets (0.01 for centimetre files such as CMU's).

    Raises:
        MissingAssetError: the file does not exist.
        InputError: the file is malformed (the message gives the line number).
    """
    path = Path(path)
    if not path.is_file():
        raise MissingAssetError(f"BVH file not found: {path}")
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not a text BVH file ({exc.reason} at byte {exc.start})") from exc
    lines = text.splitlines()
    # The hierarchy and the MOTION header are tokenised; the frame rows (most of the file) are
    # parsed line by line in one numpy conversion.
    header_end = next((i for i, line in enumerate(lines) if line.lstrip().startswith("Frame Time")), len(lines) - 1)
    r = _Reader("\n".join(lines[:header_end + 1]), str(path))
    r.expect("HIERARCHY")
    r.expect("ROOT")
    root, _ = r.next("the root joint name")
    out = {"names": [], "parents": [], "offsets": [], "channels": [], "end_sites": []}
    _parse_joint(r, root, -1, out)
    if r.peek() != "MOTION":
        raise r.error(f"expected 'MOTION' after the hierarchy, found '{r.peek()}'"
                      if r.peek() is not None else "unexpected end of file, expected 'MOTION'")
    r.expect("MOTION")
    r.expect("Frames:")
    n_tok, line = r.next("the frame count")
    if not n_tok.isdigit():
        raise r.error(f"expected a frame count, found '{n_tok}'", line)
    n_frames = int(n_tok)
    r.expect("Frame")
    r.expect("Time:")
    frame_time = r.number("the frame time")
    if not frame_time > 0:
        raise r.error(f"frame time must be positive, got {frame_time}")
    if r.peek() is not None:
        raise r.error(f"unexpected '{r.peek()}' after the frame time")
    rows = [(i + 1, line) for i, line in enumerate(lines[header_end + 1:], start=header_end + 1) if line.strip()]
    frames = _parse_frames(r, rows, n_frames, sum(len(c) for c in out["channels"]), header_end + 1)
    return BvhClip(names=tuple(out["names"]), parents=np.array(out["parents"], dtype=int),
                   offsets=np.array(out["offsets"], dtype=np.float64) * scale,
                   channels=tuple(out["channels"]), frames=frames, frame_time=float(frame_time),
                   end_sites=np.array(out["end_sites"], dtype=np.float64) * scale, scale=scale)


def _parse_frames(r: _Reader, rows: list[tuple[int, str]], n_frames: int, n_channels: int,
                  header_line: int) -> np.ndarray:
    """Frame rows (N, C) from (line number, text) pairs; each row holds exactly C numbers."""
    if len(rows) < n_frames:
        last = rows[-1][0] if rows else header_line
        raise r.error(f"the file declares {n_frames} frames but holds {len(rows)}", last)
    if len(rows) > n_frames:
        raise r.error(f"the file declares {n_frames} frames but holds more", rows[n_frames][0])
    values = [line.split() for _, line in rows]
    for i, vals in enumerate(values):
        if len(vals) != n_channels:
            raise r.error(f"frame {i} has {len(vals)} values, the hierarchy has {n_channels} channels", rows[i][0])
    try:
        frames = np.array(values, dtype=np.float64).reshape(n_frames, n_channels)
    except ValueError:
        i = next(k for k, vals in enumerate(values) if not all(_is_float(v) for v in vals))
        bad = next(v for v in values[i] if not _is_float(v))
        raise r.error(f"frame {i}: '{bad}' is not a number", rows[i][0]) from None
    if not np.all(np.isfinite(frames)):
        bad_row = int(np.nonzero(~np.all(np.isfinite(frames), axis=1))[0][0])
        raise r.error(f"frame {bad_row} holds NaN or infinite values", rows[bad_row][0])
    return frames


def _is_float(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def local_transforms(clip: BvhClip, joints=None) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame local rotations and translations of the joints.

    Args:
        clip: the parsed file.
        joints: optional joint indices to compute (others stay identity / offset).
    Returns:
        (rotations (N, J, 3, 3), translations (N, J, 3) metres, file axes); a joint without
        position channels is translated by its offset.
    """
    n, n_joints = clip.n_frames, len(clip.names)
    rot = np.broadcast_to(np.eye(3), (n, n_joints, 3, 3)).copy()
    trans = np.broadcast_to(clip.offsets, (n, n_joints, 3)).copy()
    starts = clip.channel_offsets()
    for j in range(n_joints) if joints is None else sorted(set(joints)):
        chans = clip.channels[j]
        cols = starts[j] + np.arange(len(chans))
        rot_axes = "".join(_ROTATION_CHANNELS[c] for c in chans if c in _ROTATION_CHANNELS)
        rot_cols = [c for c, name in zip(cols, chans) if name in _ROTATION_CHANNELS]
        if rot_axes:
            # Uppercase axes = intrinsic rotations in listed order: R = R_a1 · R_a2 · R_a3.
            rot[:, j] = Rotation.from_euler(rot_axes, clip.frames[:, rot_cols], degrees=True).as_matrix()
        for c, name in zip(cols, chans):
            if name in _POSITION_CHANNELS:
                trans[:, j, _POSITION_CHANNELS[name]] = clip.frames[:, c] * clip.scale
    return rot, trans


def ancestors(clip: BvhClip, joints) -> list[int]:
    """The given joint indices and all their ancestors, sorted (parents before children)."""
    out: set[int] = set()
    for j in joints:
        while j >= 0 and j not in out:
            out.add(int(j))
            j = int(clip.parents[j])
    return sorted(out)


def forward_kinematics(clip: BvhClip, joints=None) -> tuple[np.ndarray, np.ndarray]:
    """Global rotations and positions in the file's axes.

    Args:
        clip: the parsed file.
        joints: optional joint indices that are needed; only they and their ancestors are
            computed (the rest of the output is undefined). Default: all joints.
    Returns:
        (rotations (N, J, 3, 3), positions (N, J, 3) metres).
    """
    needed = range(len(clip.names)) if joints is None else ancestors(clip, joints)
    local_rot, local_trans = local_transforms(clip, needed)
    glob_rot = np.empty_like(local_rot)
    glob_pos = np.empty_like(local_trans)
    for j in needed:
        p = clip.parents[j]
        if p < 0:
            glob_rot[:, j] = local_rot[:, j]
            glob_pos[:, j] = local_trans[:, j]
        else:
            glob_rot[:, j] = glob_rot[:, p] @ local_rot[:, j]
            glob_pos[:, j] = glob_pos[:, p] + np.einsum("nij,nj->ni", glob_rot[:, p], local_trans[:, j])
    return glob_rot, glob_pos
