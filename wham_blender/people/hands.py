"""Hand keypoints per tracked person: MediaPipe's hand landmark model on crops around the body's hands.

For every tracked person and frame, each hand's square crop is found from the person's BlazePose
wrist, index and pinky points (as MediaPipe Holistic re-crops hands from the pose), cut out and
scaled to :attr:`HandSettings.crop_px`, and given to MediaPipe Hands (the legacy solution with the
``hand_landmark_full`` / ``palm_detection_full`` models bundled in the wheel; nothing is
downloaded). One Hands tracker runs per person and side in tracking mode, so after the first
frame only the landmark model runs: the cost is bounded per person, whatever the frame size.

A detection is kept only when its wrist lies near the body's wrist (otherwise the crop held the
other hand or somebody else's); its confidence is MediaPipe's hand score. Results are cached
(``io.cache``) by the clip's content, the tracks' landmarks and these settings.

Output per person (:class:`HandTrack`): ``image`` (F, 2, 21, 3) pixels (x, y) and relative depth
(z, pixels) in the upright frame, ``world`` (F, 2, 21, 3) MediaPipe's 3D hand landmarks (metres,
origin near the hand's centre, axes of the image: x right, y down, z away from the camera),
``confidence`` (F, 2) (0 = not found); hand 0 is the person's left, 1 the right. Rows where a
hand was not found are NaN.
"""
from __future__ import annotations

import hashlib
import os
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from .. import progress as progress_mod
from ..errors import InputError, MissingAssetError
from ..io.atomic import write_npz
from ..io.cache import cache_file
from ..io.npzfile import read_npz
from .detection import release_freed_memory

SIDES = ("left", "right")
# BlazePose landmark indices per side: wrist, pinky, index, thumb (hand points), shoulder, hip.
_POSE_POINTS = {"left": (15, 17, 19, 21, 11, 23), "right": (16, 18, 20, 22, 12, 24)}
FORMAT_VERSION = 1
# MediaPipe Hands labels hands as if the image were mirrored (selfie view).
_MP_LABEL = {"left": "Right", "right": "Left"}


@dataclass(frozen=True)
class HandSettings:
    """How hand crops are found and how MediaPipe Hands runs on them."""

    crop_px: int = 256             # side of the square crop given to MediaPipe
    box_scale: float = 3.6         # crop side / wrist-to-knuckle distance of the pose
    box_torso: float = 0.45        # ... and at least this fraction of the torso length
    box_min_px: float = 40.0       # never smaller than this
    box_shift: float = 0.7         # crop centre = wrist + shift × (knuckles − wrist)
    min_pose_visibility: float = 0.3
    min_detection: float = 0.5     # MediaPipe palm detection confidence
    min_tracking: float = 0.5      # MediaPipe landmark presence for keeping the tracked hand
    max_wrist_offset: float = 0.6  # detected wrist within this × crop side of the body's wrist
    track_scale: float = 2.0       # crop side / extent of last frame's hand points
    search: bool = True            # search the person's box when the pose lost a hand
    search_reach: float = 2.4      # search crop (centred on the shoulder) side / torso length
    search_every: int = 10         # a lost hand is searched for at most every N frames (bounded cost)
    search_px: int = 384
    model_complexity: int = 0      # 0 = hand_landmark_lite, 1 = hand_landmark_full (both bundled)
    stride: int = 1                # run each hand on every N-th frame of a track (the sides take turns)
                                   # and interpolate between: N = 2 halves the cost

    def __post_init__(self):
        if self.stride < 1 or self.model_complexity not in (0, 1):
            raise InputError(f"hand settings: stride must be ≥ 1 and model_complexity 0 or 1, "
                             f"got {self.stride} and {self.model_complexity}")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class HandTrack:
    """Both hands of one tracked person, on the person's frames."""

    track_id: int
    frame_ids: np.ndarray
    image: np.ndarray
    world: np.ndarray
    confidence: np.ndarray
    boxes: np.ndarray  # (F, 2, 3) crop centre x, y and side, px (NaN: no crop)

    def __len__(self) -> int:
        return len(self.frame_ids)


@dataclass
class HandTracks:
    """Hands of every tracked person of one clip, plus the cost of finding them."""

    hands: dict[int, HandTrack]
    settings: dict = field(default_factory=dict)
    seconds: float = 0.0           # time spent in cropping and MediaPipe Hands
    person_frames: int = 0         # person-frames processed
    cpu_seconds: float = 0.0       # CPU time of the same (all threads; less sensitive to a busy machine)

    def save(self, path) -> None:
        import json
        arrays = {"meta": np.array(json.dumps({"kind": "wham_capture.hands", "version": FORMAT_VERSION,
                                                "settings": self.settings, "seconds": self.seconds,
                                                "person_frames": self.person_frames,
                                                "cpu_seconds": self.cpu_seconds,
                                                "ids": sorted(self.hands)}))}
        for tid, h in self.hands.items():
            for name in ("frame_ids", "image", "world", "confidence", "boxes"):
                arrays[f"{tid}.{name}"] = np.asarray(getattr(h, name))
        write_npz(path, arrays)

    @classmethod
    def load(cls, path) -> "HandTracks":
        def check(meta):
            if meta.get("kind") != "wham_capture.hands" or int(meta.get("version", -1)) != FORMAT_VERSION:
                raise InputError(f"{path} is not a hand keypoint file of this version")

        meta, data = read_npz(path, "hand keypoint file", check_meta=check)
        hands = {}
        for tid in meta["ids"]:
            hands[int(tid)] = HandTrack(int(tid), *(data[f"{tid}.{n}"] for n in
                                                     ("frame_ids", "image", "world", "confidence", "boxes")))
        return cls(hands, meta.get("settings", {}), float(meta.get("seconds", 0.0)),
                   int(meta.get("person_frames", 0)), float(meta.get("cpu_seconds", 0.0)))


def hand_boxes(landmarks_2d: np.ndarray, settings: HandSettings = HandSettings()) -> np.ndarray:
    """Square crops (F, 2, 3): centre x, y and side in pixels per frame and side; NaN = no crop.

    ``landmarks_2d`` (F, 33, 3) BlazePose pixels + visibility."""
    lm = np.asarray(landmarks_2d, np.float64)
    out = np.full((len(lm), 2, 3), np.nan)
    for s, side in enumerate(SIDES):
        wi, pi, ii, ti, si, hi = _POSE_POINTS[side]
        wrist = lm[:, wi, :2]
        knuckles = (lm[:, pi, :2] + lm[:, ii, :2]) / 2
        vis = np.minimum(lm[:, wi, 2], np.maximum(lm[:, pi, 2], lm[:, ii, 2]))
        reach = np.linalg.norm(knuckles - wrist, axis=1)
        shoulders = (lm[:, 11, :2] + lm[:, 12, :2]) / 2
        hips = (lm[:, 23, :2] + lm[:, 24, :2]) / 2
        torso = np.linalg.norm(shoulders - hips, axis=1)
        size = np.maximum.reduce([settings.box_scale * reach, settings.box_torso * torso,
                                  np.full(len(lm), settings.box_min_px)])
        centre = wrist + settings.box_shift * (knuckles - wrist)
        ok = vis >= settings.min_pose_visibility
        out[ok, s, :2] = centre[ok]
        out[ok, s, 2] = size[ok]
    return out


def crop_square(rgb: np.ndarray, cx: float, cy: float, side: float, out_px: int) -> np.ndarray:
    """The square (cx, cy, side) of ``rgb`` resampled to (out_px, out_px, 3); outside = black."""
    import cv2

    scale = out_px / side
    M = np.array([[scale, 0, out_px / 2 - scale * cx], [0, scale, out_px / 2 - scale * cy]], np.float64)
    return cv2.warpAffine(rgb, M, (out_px, out_px), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


class HandsPool:
    """MediaPipe Hands graphs shared by every person of one pass, made on first need and reused.

    A person's tracker takes a tracking-mode graph when a hand is first looked for and gives it
    back (:meth:`release`) when the person is closed; the next taker gets it ``reset`` (the graph's
    run restarts, nothing is rebuilt). One still-mode graph serves every box search (it keeps no
    state between images). ``created`` counts the graphs ever made: it depends on how many people
    have hands found at once, never on how many come and go. Used from one thread at a time."""

    def __init__(self, settings: HandSettings):
        try:
            from mediapipe.python.solutions import hands as mp_hands
        except ImportError as exc:
            raise MissingAssetError("MediaPipe is not installed in this Python: run Preferences → Add-ons → "
                                    "WHAM Capture → Install Engine (a source checkout: bash scripts/setup.sh)") from exc
        self._module, self.settings = mp_hands, settings
        self._free: list = []
        self._all: list = []
        self._still = None

    @property
    def created(self) -> int:
        return len(self._all) + (self._still is not None)

    def acquire(self):
        if self._free:
            graph = self._free.pop()
            graph.reset()
            release_freed_memory()
            return graph
        s = self.settings
        graph = self._module.Hands(static_image_mode=False, max_num_hands=1, model_complexity=s.model_complexity,
                                   min_detection_confidence=s.min_detection, min_tracking_confidence=s.min_tracking)
        self._all.append(graph)
        return graph

    def release(self, graph) -> None:
        self._free.append(graph)

    def still(self):
        """The shared still-mode graph of the box search (two hands)."""
        if self._still is None:
            s = self.settings
            self._still = self._module.Hands(static_image_mode=True, max_num_hands=2, model_complexity=s.model_complexity,
                                             min_detection_confidence=s.min_detection)
        return self._still

    def close(self) -> None:
        for graph in self._all + ([self._still] if self._still is not None else []):
            graph.close()
        self._all.clear()
        self._free.clear()
        self._still = None


class _HandRunner:
    """One person's one hand: a tracking-mode graph of the pool while the person is followed."""

    def __init__(self, pool: HandsPool):
        self.pool = pool
        self._hands = None

    def reset(self) -> None:
        if self._hands is not None:
            self.pool.release(self._hands)
            self._hands = None

    def run(self, crop: np.ndarray):
        if self._hands is None:
            self._hands = self.pool.acquire()
        result = self._hands.process(crop)
        if not result.multi_hand_landmarks:
            return None
        norm = np.array([(p.x, p.y, p.z) for p in result.multi_hand_landmarks[0].landmark], np.float64)
        world = np.array([(p.x, p.y, p.z) for p in result.multi_hand_world_landmarks[0].landmark], np.float64)
        label = result.multi_handedness[0].classification[0]
        return norm, world, float(label.score), label.label


def _tracks_key(tracks) -> str:
    h = hashlib.sha256()
    for tid in sorted(tracks.tracks):
        t = tracks.tracks[tid]
        h.update(str(tid).encode())
        h.update(np.ascontiguousarray(t.frame_ids).tobytes())
        if t.landmarks_2d is not None:
            h.update(np.ascontiguousarray(t.landmarks_2d, dtype=np.float32).tobytes())
    return h.hexdigest()


class _PersonHands:
    """One person's two hand trackers (graphs of a :class:`HandsPool`) and the state carried from
    frame to frame."""

    def __init__(self, pool: HandsPool):
        self.pool = pool
        self.runners = [_HandRunner(pool), _HandRunner(pool)]
        self.prev = [None, None]          # last frame's 21 hand points per side (pixels)
        self.hit = [False, False]         # found in the current frame (the other side's search uses it)
        self.searched = [-10 ** 9, -10 ** 9]

    def close(self) -> None:
        """Give the person's graphs back to the pool."""
        for r in self.runners:
            r.reset()

    def frame(self, rgb, i: int, landmarks, bbox, boxes, settings: HandSettings) -> list:
        """Both hands in one frame (row ``i`` of the person): ``[(px, world, score) | None] * 2``.

        ``landmarks`` (33, 3) BlazePose pixels or None, ``bbox`` (3,) the person's WHAM box,
        ``boxes`` (2, 3) the pose's hand crops (:func:`hand_boxes`). A side the stride skips is None."""
        self.hit = [False, False]
        out = [None, None]
        for s in range(2):
            if (i + s) % settings.stride == 0:
                out[s] = _detect_one(rgb, self, i, s, landmarks, bbox, boxes[s], settings)
                self.hit[s] = out[s] is not None
        return out


class LiveHands:
    """Hands found while the clip is tracked (``pipeline._track_and_camera``): the frames of the one
    decode are fed here, in a thread of their own, with the people the tracker saw in each.

    Only frames with at most ``max_people`` valid people are done here: a crowd's frames are left
    to the later pass, which finds the hands of the people actually solved (by default one), since
    hands for everyone would overload the core the camera shares (measured on the bench's crowd clip:
    the whole command 57 s instead of 56 s even with only the tallest person's hands). The trackers of a
    tracklet not fed for ``idle_frames`` give their graphs back to the pass's :class:`HandsPool`, so
    the graphs made depend on the people handled at once, not on how many come and go (each
    MediaPipe Hands graph holds about 50 MB). What is missed here is found
    afterwards by :func:`detect_hands`, which takes every row found here and processes only the
    rest. Results are keyed by (tracklet id, frame), and ``Tracks.origins`` maps the final tracks'
    rows back to them."""

    def __init__(self, settings: HandSettings = HandSettings(), max_people: int = 2, idle_frames: int = 30):
        self.settings, self.max_people, self.idle_frames = settings, int(max_people), int(idle_frames)
        self.people: dict[int, _PersonHands] = {}
        self.pool: HandsPool | None = None
        self.rows: dict[int, int] = {}
        self.last: dict[int, int] = {}   # the last frame each open tracklet's hands were looked for
        self.found: dict[tuple[int, int], list] = {}
        self.seconds = self.cpu_seconds = 0.0
        self.person_frames = 0

    def feed(self, index: int, rgb: np.ndarray, people) -> None:
        """One frame: ``people`` = [(tracklet id, (33, 3) landmarks, (4,) xyxy box)] of valid detections."""
        start, start_cpu = time.perf_counter(), time.process_time()
        if len(people) > self.max_people:
            people = []  # a crowd: left to the later pass (see the class docstring)
        for tid, landmarks, box in people:
            state = self.people.get(tid)
            if state is None:
                if self.pool is None:
                    self.pool = HandsPool(self.settings)
                state = self.people[tid] = _PersonHands(self.pool)
            i = self.rows.get(tid, 0)
            self.rows[tid] = i + 1
            landmarks = np.asarray(landmarks, np.float64)
            x0, y0, x1, y1 = map(float, box)
            bbox = np.array([(x0 + x1) / 2, (y0 + y1) / 2, max(x1 - x0, y1 - y0) / 200.0])
            boxes = hand_boxes(landmarks[None], self.settings)[0]
            self.found[(int(tid), int(index))] = state.frame(rgb, i, landmarks, bbox, boxes, self.settings)
            self.last[tid] = int(index)
            self.person_frames += 1
        for tid in [t for t, f in self.last.items() if index - f > self.idle_frames]:
            del self.last[tid]
            self.people.pop(tid).close()  # not fed for a while (gone, or in a crowd): free its trackers
        self.seconds += time.perf_counter() - start
        self.cpu_seconds += time.process_time() - start_cpu

    def close(self) -> None:
        for state in self.people.values():
            state.close()
        self.people.clear()
        if self.pool is not None:
            self.pool.close()


def detect_hands(video_path, tracks, settings: HandSettings = HandSettings(), progress=None,
                 cache_dir=None, track_ids=None, live: LiveHands | None = None) -> HandTracks:
    """Hand landmarks of every tracked person (or of ``track_ids``) in one pass over the clip.

    ``live``: hands already found during tracking (:class:`LiveHands`, with ``tracks.origins``);
    only the rows it did not cover are processed here, and the clip is not decoded when it
    covered them all."""
    from ..io.video import file_sha256

    sink = progress_mod.ensure(progress)
    ids = sorted(tracks.tracks) if track_ids is None else sorted(int(i) for i in track_ids)
    unknown = [i for i in ids if i not in tracks.tracks]
    if unknown:
        raise InputError(f"track id(s) {', '.join(map(str, unknown))} not found; the tracks have "
                         f"{', '.join(map(str, sorted(tracks.tracks))) or 'none'}")
    cache = cache_file(cache_dir, "hands", clip=file_sha256(str(video_path)), tracks=_tracks_key(tracks),
                       ids=ids, settings=settings.to_dict(), version=FORMAT_VERSION)
    if cache is not None and os.path.exists(cache):
        return HandTracks.load(cache)
    per, todo = {}, {}
    origins = getattr(tracks, "origins", None) or {}
    for tid in ids:
        t = tracks.tracks[tid]
        F = len(t.frame_ids)
        lm2d = t.landmarks_2d
        boxes = np.full((F, 2, 3), np.nan) if lm2d is None else hand_boxes(lm2d, settings)
        p = per[tid] = dict(track=t, boxes=boxes, row={int(f): i for i, f in enumerate(t.frame_ids)},
                            image=np.full((F, 2, 21, 3), np.nan), world=np.full((F, 2, 21, 3), np.nan),
                            conf=np.zeros((F, 2)), state=None)
        origin = origins.get(tid)
        for i, f in enumerate(t.frame_ids):
            got = None if live is None or origin is None else live.found.get((int(origin[i]), int(f)))
            if got is None:
                todo.setdefault(int(f), []).append(tid)
                continue
            for s, hand in enumerate(got):
                if hand is not None:
                    _store(p, i, s, *hand)
    seconds, cpu, person_frames = (live.seconds, live.cpu_seconds, live.person_frames) if live else (0.0, 0.0, 0)
    pool = HandsPool(settings) if todo else None
    try:
        if todo:
            more = _run_frames(video_path, tracks, per, todo, settings, sink, pool)
            seconds, cpu, person_frames = seconds + more[0], cpu + more[1], person_frames + more[2]
    finally:
        if pool is not None:
            pool.close()
    if settings.stride > 1:
        for p in per.values():
            _interpolate_skipped(p, settings.stride)
    hands = {tid: HandTrack(tid, np.asarray(per[tid]["track"].frame_ids, np.int64),
                            per[tid]["image"].astype(np.float32), per[tid]["world"].astype(np.float32),
                            per[tid]["conf"].astype(np.float32), per[tid]["boxes"].astype(np.float32))
             for tid in ids}
    result = HandTracks(hands, settings.to_dict(), seconds, person_frames, cpu)
    if cache is not None:
        result.save(cache)
    return result


def _run_frames(video_path, tracks, per, todo: dict, settings: HandSettings, sink, pool: HandsPool):
    """One pass over the frames in ``todo`` ({frame: [track ids]}); returns (wall s, CPU s, person-frames)."""
    from ..io.video import iter_frames

    seconds, cpu, person_frames = 0.0, 0.0, 0
    stride = int(getattr(tracks, "settings", {}).get("stride", 1) or 1)
    frames = sorted(todo)
    total = len(frames)
    done = 0
    for index, rgb in iter_frames(str(video_path), frames[0], frames[-1] + 1, max(stride, 1)):
        if index not in todo:
            continue
        start, start_cpu = time.perf_counter(), time.process_time()
        for tid in todo[index]:
            p = per[tid]
            i = p["row"][index]
            if p["state"] is None:
                p["state"] = _PersonHands(pool)
            t = p["track"]
            landmarks = None if t.landmarks_2d is None else t.landmarks_2d[i]
            person_frames += 1
            for s, hand in enumerate(p["state"].frame(rgb, i, landmarks, t.bbox[i], p["boxes"][i], settings)):
                if hand is not None:
                    _store(p, i, s, *hand)
            if index >= int(t.frame_ids[-1]):  # the person's last frame: their graphs go back to the pool
                p["state"].close()
                p["state"] = None
        seconds += time.perf_counter() - start
        cpu += time.process_time() - start_cpu
        done += 1
        if done % 10 == 0 or done == total:
            sink.update("find hands", done, total, f"frame {index}")
    return seconds, cpu, person_frames


def _interpolate_skipped(p: dict, stride: int) -> None:
    """Fill the rows a stride skipped between two detections of the same hand (linear)."""
    for s in range(2):
        found = np.nonzero(p["conf"][:, s] > 0)[0]
        for a, b in zip(found[:-1], found[1:]):
            if 1 < b - a <= stride:
                for i in range(a + 1, b):
                    u = (i - a) / (b - a)
                    for key in ("image", "world"):
                        p[key][i, s] = (1 - u) * p[key][a, s] + u * p[key][b, s]
                    p["conf"][i, s] = min(p["conf"][a, s], p["conf"][b, s])


def _landmark_box(px: np.ndarray, settings: HandSettings) -> np.ndarray:
    """Crop (cx, cy, side) around last frame's 21 hand points (MediaPipe's own tracking ROI)."""
    lo, hi = px[:, :2].min(0), px[:, :2].max(0)
    return np.array([*(lo + hi) / 2, max(settings.track_scale * float(np.max(hi - lo)), settings.box_min_px)])


def _detect_one(rgb: np.ndarray, state: _PersonHands, i: int, s: int, landmarks, bbox, pose_box,
                settings: HandSettings):
    """One hand of one person in one frame: crop from last frame's hand, else the pose, else search.

    Returns ``(px (21, 3), world (21, 3), score)`` or None; ``state.prev`` follows the result."""
    side_name = SIDES[s]
    runner = state.runners[s]
    prev = state.prev[s]
    wi = _POSE_POINTS[side_name][0]
    pose_wrist = None if landmarks is None or landmarks[wi, 2] < 0.5 else landmarks[wi, :2]
    box, anchor, strict = None, None, False
    if prev is not None:
        box = _landmark_box(prev, settings)
        anchor = prev[0, :2]
        # the body says the hand went elsewhere: keep following the hand only while MediaPipe
        # still calls it this side's hand (BlazePose does lose raised arms with high visibility)
        strict = pose_wrist is not None and np.linalg.norm(pose_wrist - anchor) > box[2]
    if box is None and np.isfinite(pose_box[2]):
        box, anchor = pose_box, pose_wrist
    if box is None:
        found = _search(rgb, state, i, s, landmarks, bbox, settings)
        state.prev[s] = None if found is None else found[0]
        return found
    cx, cy, side = box
    crop = crop_square(rgb, cx, cy, side, settings.crop_px)
    found = runner.run(crop)
    state.prev[s] = None
    if found is None:
        return None
    norm, world, score, label = found
    if strict and label != _MP_LABEL[side_name]:
        runner.reset()
        return None
    px = _to_pixels(norm, cx, cy, side, settings)
    if anchor is not None and np.linalg.norm(px[0, :2] - anchor) > settings.max_wrist_offset * side:
        runner.reset()  # tracking the wrong hand: start over with a palm search next frame
        return None
    state.prev[s] = px
    return px, world, score


def _to_pixels(norm: np.ndarray, cx: float, cy: float, side: float, settings: HandSettings) -> np.ndarray:
    px = np.empty((21, 3))
    px[:, 0] = cx + (norm[:, 0] - 0.5) * side
    px[:, 1] = cy + (norm[:, 1] - 0.5) * side
    px[:, 2] = norm[:, 2] * side
    return px


def _store(p: dict, i: int, s: int, px: np.ndarray, world: np.ndarray, score: float) -> None:
    p["image"][i, s] = px
    p["world"][i, s] = world
    p["conf"][i, s] = score


def _search(rgb: np.ndarray, state: _PersonHands, i: int, s: int, landmarks, bbox, settings: HandSettings):
    """Both hands searched in the person's box (the pose lost this hand): the one MediaPipe calls
    this side (its labels are mirrored: "Right" is the person's left in an unmirrored image)."""
    if not settings.search or i - state.searched[s] < settings.search_every:
        return None
    state.searched[s] = i
    cx, cy, scale = bbox
    side = float(scale) * 200.0
    if landmarks is not None:  # within arm's reach of this side's shoulder
        lm = landmarks
        torso = np.linalg.norm((lm[11, :2] + lm[12, :2]) / 2 - (lm[23, :2] + lm[24, :2]) / 2)
        if torso > 0:
            cx, cy = lm[_POSE_POINTS[SIDES[s]][4], :2]
            side = settings.search_reach * torso
    if not side > 0:
        return None
    crop = crop_square(rgb, cx, cy, side, settings.search_px)
    result = state.pool.still().process(crop)
    want = _MP_LABEL[SIDES[s]]
    other = state.prev[1 - s] if state.hit[1 - s] else None
    for lm, wl, hd in zip(result.multi_hand_landmarks or [], result.multi_hand_world_landmarks or [],
                          result.multi_handedness or []):
        label = hd.classification[0]
        if label.label != want:
            continue
        norm = np.array([(q.x, q.y, q.z) for q in lm.landmark])
        px = _to_pixels(norm, cx, cy, side, settings)
        if other is not None and np.linalg.norm(px[0, :2] - other[0, :2]) < 0.3 * _landmark_box(px, settings)[2]:
            continue  # the other side's hand
        return px, np.array([(q.x, q.y, q.z) for q in wl.landmark]), float(label.score)
    return None
