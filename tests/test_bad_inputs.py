"""The bad-input table (docs/bad-inputs.md): every row runs the real CLI as a subprocess on a
file made here (tiny OpenCV clips, forged results, gyro logs, weights, paths, faults) and checks

- the exit status and the one ``error:`` (or ``warning:``) line the row promises, no traceback;
- that every input and every earlier output is byte-for-byte untouched and no temporary file is
  left beside an output.

Rows are ``Case(id, argv, expect)`` with ``{name}`` placeholders filled from the ``files``
fixture. The full-disk and read-only rows use a tiny tmpfs when this runs as root (mounting
works), else an ``RLIMIT_FSIZE``-limited child / a ``chmod 555`` folder — both are real
OS-level write failures.
"""
from __future__ import annotations

import hashlib
import json
import os
import pickle
import re
import resource
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO

cv2 = pytest.importorskip("cv2")

# ------------------------------------------------------------------------------------------
# files
# ------------------------------------------------------------------------------------------


def write_clip(path: Path, width: int, height: int, n: int = 40, fourcc: str = "mp4v", fps=30.0) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (width, height))
    assert writer.isOpened(), f"OpenCV cannot write {fourcc} {width}x{height}"
    x = np.linspace(0, 255, width, dtype=np.float32)
    rng = np.random.default_rng(0)
    for i in range(n):
        frame = np.empty((height, width, 3), np.uint8)
        frame[:] = ((x + 8 * i) % 256).astype(np.uint8)[None, :, None]
        frame = np.clip(frame + rng.integers(0, 20, frame.shape), 0, 255).astype(np.uint8)
        writer.write(frame)
    writer.release()
    return path


def results_arrays(n_frames: int = 45) -> dict:
    """A valid results file's arrays (the contract of io/results.py), built here."""
    from wham_blender.io.results import PersonResult, Results

    f = np.arange(n_frames)
    eye = np.broadcast_to(np.eye(3, dtype=np.float32), (n_frames, 24, 3, 3)).copy()
    cam_R = np.broadcast_to(np.diag([1.0, -1.0, -1.0]).astype(np.float32), (n_frames, 3, 3)).copy()
    trans = np.stack([f / 30.0, np.full(n_frames, 0.9), np.full(n_frames, -4.0)], 1).astype(np.float32)
    person = PersonResult(track_id=0, frame_ids=f.astype(np.int64), pose_cam=eye, pose_world=eye,
                          betas=np.zeros((n_frames, 10), np.float32), trans_cam=trans, trans_world=trans,
                          contact=np.zeros((n_frames, 4), np.float32))
    K = np.array([[200, 0, 80], [0, 200, 60], [0, 0, 1]], np.float32)
    return Results(fps=30.0, n_frames=n_frames, width=160, height=120, intrinsics=K, cam_R=cam_R,
                   cam_angvel=np.zeros((n_frames, 6), np.float32), camera_source="static",
                   persons={0: person})


def rewrite_npz(src: Path, dst: Path, change) -> Path:
    """Copy an npz with ``change(dict of arrays)`` applied (written with pickles allowed, so an
    object array can be planted the way another tool would)."""
    with np.load(src, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    change(arrays)
    np.savez(dst, **arrays)
    return dst


def meta_change(**updates):
    def change(arrays):
        meta = json.loads(str(arrays["meta"]))
        for key, value in updates.items():
            if key == "__replace__":
                meta = value
            else:
                meta[key] = value
        arrays["meta"] = np.array(json.dumps(meta))
    return change


def forged_header_npz(dst: Path, frames: int) -> Path:
    """A results-like npz whose cam_R header claims ``frames`` frames but holds 36 bytes (the
    file that used to make the loader allocate gigabytes)."""
    header = {"descr": "<f4", "fortran_order": False, "shape": (frames, 3, 3)}
    with zipfile.ZipFile(dst, "w") as archive:
        with archive.open("video.cam_R.npy", "w") as handle:
            np.lib.format.write_array_header_1_0(handle, header)
            handle.write(b"\0" * 36)
        meta = np.array(json.dumps({"schema": "wham_capture.results", "schema_version": 1, "fps": 30,
                                    "n_frames": frames, "width": 160, "height": 120,
                                    "camera_source": "static", "persons": {}}))
        with archive.open("meta.npy", "w") as handle:
            np.lib.format.write_array(handle, meta)
    return dst


class _Evil:
    """Unpickling this runs os.system (what a malicious model file does)."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def gyro_csv(path: Path, value: str = "0.01", at: int = 50) -> Path:
    lines = ["time,gx,gy,gz"]
    for i in range(200):
        v = value if i == at else "0.01"
        lines.append(f"{i / 200:.4f},{v},0.02,-0.01")
    path.write_text("\n".join(lines) + "\n")
    return path


def _can_mount() -> bool:
    return hasattr(os, "geteuid") and os.geteuid() == 0 and shutil.which("mount") is not None


def _mount_tmpfs(folder: Path, options: str) -> bool:
    folder.mkdir(parents=True, exist_ok=True)
    if not _can_mount():
        return False
    return subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)],
                          capture_output=True).returncode == 0


def _engine(*argv, env=None, preexec=None, timeout=240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "wham_blender", *argv], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout, env=env, preexec_fn=preexec)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad")
    f = {"root": root}
    f["clip"] = write_clip(root / "clip.mp4", 160, 120, n=45)
    f["clip_copy"] = root / "a.mp4"
    shutil.copy(f["clip"], f["clip_copy"])
    f["tiny1"] = write_clip(root / "tiny1.avi", 1, 1, fourcc="MJPG")
    f["tiny2"] = write_clip(root / "tiny2.mp4", 2, 2)
    f["wide"] = write_clip(root / "wide.mp4", 200, 64)
    f["tall"] = write_clip(root / "tall.mp4", 16, 2000)
    full_avi = write_clip(root / "full.avi", 160, 120, n=60, fourcc="MJPG")
    data = full_avi.read_bytes()
    (root / "trunc.avi").write_bytes(data[: len(data) // 2])
    f["trunc_avi"] = root / "trunc.avi"
    data = f["clip"].read_bytes()
    (root / "trunc.mp4").write_bytes(data[: len(data) // 2])
    f["trunc_mp4"] = root / "trunc.mp4"
    (root / "empty.mp4").write_bytes(b"")
    f["empty"] = root / "empty.mp4"
    (root / "text.mp4").write_text("not a video\n" * 50)
    f["text"] = root / "text.mp4"
    (root / "folder.mp4").mkdir()
    f["folder"] = root / "folder.mp4"
    (root / "plainfile").write_text("x")
    f["plainfile"] = root / "plainfile"
    (root / "outdir").mkdir()
    f["outdir"] = root / "outdir"
    # results and variants
    res = results_arrays()
    f["results"] = res.save(root / "r.npz")
    f["res_text"] = root / "res_text.npz"
    f["res_text"].write_text("hello")
    raw = f["results"].read_bytes()
    (root / "res_trunc.npz").write_bytes(raw[: len(raw) // 2])
    f["res_trunc"] = root / "res_trunc.npz"
    f["res_object"] = rewrite_npz(f["results"], root / "res_object.npz",
                                  lambda a: a.__setitem__("video.cam_position",
                                                          np.array([{"x": 1}] * 45, dtype=object)))
    f["res_metalist"] = rewrite_npz(f["results"], root / "res_metalist.npz", meta_change(__replace__=[1, 2, 3]))
    f["res_fpsstr"] = rewrite_npz(f["results"], root / "res_fpsstr.npz", meta_change(fps="30"))

    def bad_id(arrays):
        meta = json.loads(str(arrays["meta"]))
        meta["persons"] = {"a": meta["persons"]["0"]}
        arrays["meta"] = np.array(json.dumps(meta))
        for key in [k for k in arrays if k.startswith("person.0.")]:
            arrays["person.a." + key[len("person.0."):]] = arrays.pop(key)
    f["res_badid"] = rewrite_npz(f["results"], root / "res_badid.npz", bad_id)
    f["res_huge"] = forged_header_npz(root / "res_huge.npz", 60_000_000)
    # camera, tracks
    cam = _engine("camera", str(f["clip"]), "-o", str(root / "cam.npz"), "--camera", "static")
    assert cam.returncode == 0, cam.stderr
    f["cam"] = root / "cam.npz"
    long_clip = write_clip(root / "long.mp4", 160, 120, n=180)
    cam = _engine("camera", str(long_clip), "-o", str(root / "cam180.npz"), "--camera", "static")
    assert cam.returncode == 0, cam.stderr
    f["cam180"] = root / "cam180.npz"
    trk = _engine("track", str(f["clip"]), "-o", str(root / "tracks.npz"), "--fast")
    assert trk.returncode == 0, trk.stderr
    f["tracks"] = root / "tracks.npz"
    raw = f["tracks"].read_bytes()
    (root / "tracks_trunc.npz").write_bytes(raw[: len(raw) // 2])
    f["tracks_trunc"] = root / "tracks_trunc.npz"
    # gyro logs
    f["gyro_big"] = gyro_csv(root / "gyro_big.csv", "1e308")
    f["gyro_nan"] = gyro_csv(root / "gyro_nan.csv", "nan")
    # weights / SMPL
    f["ckpt62"] = root / "tiny.pth.tar"
    f["ckpt62"].write_bytes(pickle.dumps({"model": {}, "epoch": 1, "x": "y" * 10}, protocol=2)[:62]
                            .ljust(62, b"."))
    f["ckpt_dict"] = root / "dict.pth.tar"
    f["ckpt_dict"].write_bytes(pickle.dumps({"model": {"w": 1.0}}))
    import torch

    torch.save({"model": {"w": torch.zeros(3)}, "epoch": 1}, root / "small.pth.tar")
    f["ckpt_small"] = root / "small.pth.tar"
    f["marker"] = root / "PWNED"
    evil = root / "smpl_evil"
    evil.mkdir()
    (evil / "SMPL_NEUTRAL.pkl").write_bytes(pickle.dumps(_Evil(f["marker"])))
    f["smpl_evil"] = evil
    f["smpl_empty"] = root / "smpl_empty"
    f["smpl_empty"].mkdir()
    yield f
    for name in ("full", "ro"):
        mount = root / name
        if mount.is_mount():
            subprocess.run(["umount", str(mount)], capture_output=True)


# ------------------------------------------------------------------------------------------
# the table
# ------------------------------------------------------------------------------------------

@dataclass
class Case:
    id: str
    argv: tuple
    rc: int = 1
    expect: str = ""                 # regex on the last error/warning line (or stdout for rc 0)
    warning: str = ""                # regex a 'warning:' line must match
    absent: tuple = ()               # placeholders of outputs that must not exist afterwards
    max_seconds: float | None = None
    extra: dict = field(default_factory=dict)


CASES = [
    # --- clips
    Case("clip-missing", ("track", "{root}/nope.mp4", "-o", "{root}/o1.npz"), expect=r"clip not found", absent=("o1",)),
    Case("clip-is-folder", ("track", "{folder}", "-o", "{root}/o2.npz"), expect=r"is not a file", absent=("o2",)),
    Case("clip-empty-file", ("track", "{empty}", "-o", "{root}/o3.npz"), expect=r"the file is empty", absent=("o3",)),
    Case("clip-text-file", ("track", "{text}", "-o", "{root}/o4.npz"), expect=r"cannot open it as a video", absent=("o4",)),
    Case("clip-1x1", ("track", "{tiny1}", "-o", "{root}/o5.npz"), expect=r"frame size 1×1 is outside the supported bounds \(each side 32–8192 px", absent=("o5",)),
    Case("clip-2x2", ("track", "{tiny2}", "-o", "{root}/o6.npz"), expect=r"frame size 2×2 is outside", absent=("o6",)),
    Case("clip-16x2000", ("capture", "{tall}", "-o", "{root}/o7.npz"), expect=r"frame size 16×2000 is outside", absent=("o7",)),
    Case("clip-200x64-no-crash", ("track", "{wide}", "-o", "{root}/o8.npz", "--fast"), rc=0, expect=r"0 track\(s\)"),
    Case("clip-truncated-avi", ("track", "{trunc_avi}", "-o", "{root}/o9.npz", "--fast"), rc=0, expect=r"track\(s\)",
         warning=r"truncated or damaged: its header says 60 frames, only \d+ are usable"),
    Case("clip-truncated-mp4", ("track", "{trunc_mp4}", "-o", "{root}/o10.npz"), expect=r"cannot open it as a video", absent=("o10",)),
    # --- options (all refused before tracking: a capture would take minutes)
    Case("focal-negative", ("capture", "{clip}", "-o", "{root}/o11.npz", "--focal", "-1"), expect=r"--focal must be a positive number, got -1", max_seconds=15, absent=("o11",)),
    Case("fov-zero", ("capture", "{clip}", "-o", "{root}/o12.npz", "--fov", "0"), expect=r"--fov must be .* between 0 and 180", max_seconds=15, absent=("o12",)),
    Case("fov-nan", ("camera", "{clip}", "-o", "{root}/o13.npz", "--fov", "nan"), expect=r"--fov must be", absent=("o13",)),
    Case("stride-zero", ("track", "{clip}", "-o", "{root}/o14.npz", "--stride", "0"), expect=r"--stride must be ≥ 1", absent=("o14",)),
    Case("stop-before-start", ("track", "{clip}", "-o", "{root}/o15.npz", "--start", "10", "--stop", "5"), expect=r"--stop \(5\) must be after --start \(10\)", absent=("o15",)),
    Case("focal-mm-alone", ("camera", "{clip}", "-o", "{root}/o16.npz", "--focal-mm", "26"), expect=r"--focal-mm and --sensor-mm go together", absent=("o16",)),
    # --- outputs never destroy inputs
    Case("track-output-is-clip", ("track", "{clip_copy}", "-o", "{clip_copy}"), expect=r"is the clip given as input; writing it would destroy the input"),
    Case("capture-output-is-clip", ("capture", "{clip_copy}", "-o", "{clip_copy}"), expect=r"is the clip given as input"),
    Case("camera-output-is-tracks", ("camera", "{clip}", "--tracks", "{tracks}", "-o", "{tracks}"), expect=r"is the tracks file given as input"),
    Case("bake-blend-is-results", ("bake", "{results}", "--blend", "{results}"), expect=r"--blend .* is the results file given as input"),
    Case("bake-two-outputs-same", ("bake", "{results}", "--fbx", "{root}/x.fbx", "--glb", "{root}/x.fbx"), expect=r"--glb and --fbx are the same file", absent=("x.fbx",)),
    Case("output-is-folder", ("track", "{clip}", "-o", "{outdir}"), expect=r"is a folder; give a file path"),
    Case("output-under-a-file", ("bake", "{results}", "--glb", "{plainfile}/x.glb"), expect=r"is a file, not a folder"),
    Case("bake-folder-missing", ("bake", "{results}", "--glb", "{root}/newdir/sub/x.glb"), expect=r"the folder of --glb: .*newdir/sub does not exist; create it first"),
    Case("output-folder-read-only", ("bake", "{results}", "--glb", "{ro}/x.glb"), expect=r"is not writable", extra={"ro": True}),
    Case("cache-is-a-file", ("track", "{clip}", "-o", "{root}/o17.npz", "--cache", "{plainfile}"), expect=r"--cache: .* is a file, not a folder", absent=("o17",)),
    Case("bake-nothing-to-write", ("bake", "{results}"), expect=r"nothing to write"),
    # --- results files
    Case("results-missing", ("bake", "{root}/none.npz", "--glb", "{root}/o18.glb"), expect=r"results file not found", absent=("o18.glb",)),
    Case("results-not-npz", ("bake", "{res_text}", "--glb", "{root}/o19.glb"), expect=r"is not a results file", absent=("o19.glb",)),
    Case("results-truncated", ("bake", "{res_trunc}", "--glb", "{root}/o20.glb"), expect=r"is not a results file|truncated", absent=("o20.glb",)),
    Case("results-object-array", ("bake", "{res_object}", "--glb", "{root}/o21.glb"), expect=r"'video.cam_position': holds Python objects", absent=("o21.glb",)),
    Case("results-meta-json-list", ("bake", "{res_metalist}", "--glb", "{root}/o22.glb"), expect=r"'meta': expected a JSON object, got a JSON list", absent=("o22.glb",)),
    Case("results-fps-string", ("bake", "{res_fpsstr}", "--glb", "{root}/o23.glb"), expect=r"'meta.fps': expected a number, got '30'", absent=("o23.glb",)),
    Case("results-person-id-not-int", ("bake", "{res_badid}", "--glb", "{root}/o24.glb"), expect=r"person id 'a' is not a non-negative integer", absent=("o24.glb",)),
    Case("results-claims-6e7-frames", ("bake", "{res_huge}", "--glb", "{root}/o25.glb"), expect=r"header claims shape \(60000000, 3, 3\)", max_seconds=20, absent=("o25.glb",)),
    # --- camera / tracks files
    Case("solve-camera-other-clip", ("solve", "{clip}", "--tracks", "{tracks}", "--camera-file", "{cam180}", "-o", "{root}/o26.npz"), expect=r"camera file .* has 180 frames but the clip .* has 45", absent=("o26",)),
    Case("solve-tracks-truncated", ("solve", "{clip}", "--tracks", "{tracks_trunc}", "--camera-file", "{cam}", "-o", "{root}/o27.npz"), expect=r"cannot read tracks file .*truncated", absent=("o27",)),
    Case("solve-camera-is-results", ("solve", "{clip}", "--tracks", "{tracks}", "--camera-file", "{results}", "-o", "{root}/o28.npz"), expect=r"is not a camera file \(no cam_R array\)", absent=("o28",)),
    # --- gyro logs (read before tracking)
    Case("gyro-1e308", ("capture", "{clip}", "-o", "{root}/o29.npz", "--gyro", "{gyro_big}"), expect=r"line 52: gyro value [0-9.e+]+ is beyond any gyroscope", max_seconds=15, absent=("o29",)),
    Case("gyro-nan", ("camera", "{clip}", "-o", "{root}/o30.npz", "--gyro", "{gyro_nan}"), expect=r"NaN or infinite", absent=("o30",)),
    # --- weights and SMPL
    Case("check-62-byte-pickle", ("check", "--checkpoint", "{ckpt62}"), expect=r"tiny.pth.tar is not a readable PyTorch checkpoint|refused|not an official WHAM checkpoint"),
    Case("check-checkpoint-wrong-tensors", ("check", "--checkpoint", "{ckpt_small}"), expect=r"small.pth.tar is not an official WHAM checkpoint: it holds 1 network tensors, the WHAM network has 83"),
    Case("capture-checkpoint-not-wham", ("capture", "{clip}", "-o", "{root}/o31.npz", "--checkpoint", "{ckpt_dict}", "--smpl", "{smpl_empty}"), expect=r"dict.pth.tar", max_seconds=20, absent=("o31",)),
    Case("bake-smpl-malicious-pickle", ("bake", "{results}", "--glb", "{root}/o32.glb", "--smpl", "{smpl_evil}"), expect=r"SMPL_NEUTRAL.pkl: .*not array data|refuse", absent=("o32.glb", "PWNED")),
    Case("solve-smpl-without-checkpoint", ("solve", "{clip}", "--tracks", "{tracks}", "--camera-file", "{cam}", "-o", "{root}/o33.npz", "--smpl", "{smpl_empty}"),
         expect=r"no SMPL neutral model|no person", warning=r"--smpl is used only with --checkpoint", absent=("o33",)),
    # --- faults
    Case("disk-full-mid-write", ("camera", "{clip}", "-o", "{full}/cam.npz", "--camera", "static"), expect=r"No space left on device|File too large", extra={"full": True}),
    Case("damaged-cache-entry-rebuilt", ("track", "{clip}", "-o", "{root}/o34.npz", "--fast", "--cache", "{root}/cache"), rc=0, expect=r"track\(s\)",
         warning=r"cache entry .*tracks-.*\.npz is damaged .*; rebuilding it", extra={"damaged_cache": True}),
]


def _fill(argv, f) -> list[str]:
    return [re.sub(r"\{(\w+)\}", lambda m: str(f[m.group(1)]), a) for a in argv]


def _digest(path: Path) -> str | None:
    if not path.is_file():
        return None
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _snapshot(root: Path) -> dict:
    return {p: _digest(p) for p in root.rglob("*") if p.is_file() and not p.is_relative_to(root / "cache")}


def _limit_file_size():
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (2048, 2048))


def _prepare_full(f) -> tuple[Path, object]:
    """An output folder on a full disk, holding an earlier (good) output. Returns (folder,
    preexec for the child)."""
    folder = f["root"] / "full"
    if folder.is_mount() or _mount_tmpfs(folder, "size=32k"):
        earlier = folder / "cam.npz"
        if not earlier.exists():
            shutil.copy(f["cam"], earlier)
            try:                                               # take what is left
                with open(folder / "filler", "wb", buffering=0) as handle:
                    while True:
                        handle.write(b"\0" * 512)
            except OSError:
                pass
        return folder, None
    folder.mkdir(exist_ok=True)
    if not (folder / "cam.npz").exists():
        shutil.copy(f["cam"], folder / "cam.npz")
    return folder, _limit_file_size          # not root: the kernel refuses writes past 2 KiB


def _prepare_ro(f) -> Path:
    folder = f["root"] / "ro"
    if folder.is_mount() or _mount_tmpfs(folder, "ro,size=16k"):
        return folder
    folder.mkdir(exist_ok=True)
    folder.chmod(0o555)
    return folder


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.id)
def test_bad_input_gives_one_line_and_touches_nothing(case, files):
    f = dict(files)
    preexec = None
    if case.extra.get("full"):
        f["full"], preexec = _prepare_full(f)
    if case.extra.get("ro"):
        f["ro"] = _prepare_ro(f)
    if case.extra.get("damaged_cache"):
        first = _engine("track", str(f["clip"]), "-o", str(f["root"] / "o34.npz"), "--fast",
                        "--cache", str(f["root"] / "cache"))
        assert first.returncode == 0, first.stderr
        (f["root"] / "o34.npz").unlink()
        entry = next((f["root"] / "cache").glob("tracks-*.npz"))
        entry.write_bytes(entry.read_bytes()[:100])          # what a kill mid-write used to leave
    watched = [f["root"]] + ([f["full"]] if "full" in f and f["full"] != f["root"] else [])
    before = {}
    for folder in watched:
        before.update(_snapshot(folder))
    argv = _fill(case.argv, f)
    started = time.monotonic()
    run = _engine(*argv, preexec=preexec)
    elapsed = time.monotonic() - started
    out = run.stdout + run.stderr
    assert "Traceback" not in out, out
    assert run.returncode == case.rc, out
    lines = [l for l in run.stderr.splitlines() if l.startswith(("error:", "warning:"))]
    if case.rc != 0:
        errors = [l for l in lines if l.startswith("error:")]
        assert len(errors) == 1, out
        assert re.search(case.expect, errors[0]), errors[0]
    else:
        assert re.search(case.expect, run.stdout), out
    if case.warning:
        assert any(l.startswith("warning:") and re.search(case.warning, l) for l in lines), out
    if case.max_seconds is not None:
        assert elapsed < case.max_seconds, f"took {elapsed:.1f} s: the check came late"
    after = {}
    for folder in watched:
        after.update(_snapshot(folder))
    for path, digest in before.items():
        assert after.get(path) == digest, f"{path} was changed or removed"
    created = [p for p in after if p not in before]
    stray = [p for p in created if p.name.startswith(".") and ".tmp" in p.name]
    assert not stray, f"temporary files left: {stray}"
    for name in case.absent:
        assert not any(p.name.startswith(name) for p in created), f"{name} was written: {created}"
    if case.rc != 0:
        assert not created, f"a failed run wrote {created}"


def test_results_claiming_6e7_frames_fail_fast_in_low_memory(files):
    """The header check refuses the forged file from a child whose address space is capped
    (an allocation of the claimed 2.2 GB would fail with MemoryError, not this message)."""
    code = ("import resource, sys; resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30));"
            "from wham_blender.io import results;"
            "from wham_blender.errors import InputError\n"
            "try:\n results.load(sys.argv[1])\n"
            "except InputError as e:\n print('refused:', e)\n")
    run = subprocess.run([sys.executable, "-c", code, str(files["res_huge"])], cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 0 and "refused:" in run.stdout and "60000000" in run.stdout, run.stderr


def test_kill_mid_run_leaves_the_earlier_output_and_no_fragment(files, tmp_path):
    """SIGKILL as soon as the engine reports progress (an event): the earlier output keeps its
    bytes and no partial or temporary file appears."""
    out = tmp_path / "tracks.npz"
    shutil.copy(files["tracks"], out)
    before = _digest(out)
    proc = subprocess.Popen([sys.executable, "-m", "wham_blender", "track", str(files["clip"]), "-o", str(out),
                             "--progress", "json", "--cache", str(tmp_path / "cache")],
                            cwd=REPO, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    try:
        for line in proc.stderr:
            if line.startswith("{") and '"stage"' in line:
                break
        proc.kill()
    finally:
        proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    assert _digest(out) == before
    leftovers = [p for p in tmp_path.rglob("*") if p.is_file() and p != out]
    assert all(not p.name.startswith(".") for p in leftovers), leftovers
    again = _engine("track", str(files["clip"]), "-o", str(out), "--fast", "--cache", str(tmp_path / "cache"))
    assert again.returncode == 0 and "Traceback" not in again.stderr, again.stderr


@pytest.mark.parametrize("kind", ["wham_output.pkl", "hmr4d_results.pt"])
def test_cli_bake_takes_foreign_results_as_the_docs_say(kind, tmp_path):
    """README: `bake` also takes the WHAM demo's wham_output.pkl and GVHMR's hmr4d_results.pt
    (the CLI used to refuse them as 'not a results file' before bpy started)."""
    pytest.importorskip("bpy")
    joblib = pytest.importorskip("joblib")
    import torch

    from test_bake_data import walk_results, write_clip
    from test_foreign_results import gvhmr_layout, wham_layout

    truth = walk_results(gap=None)
    clip = write_clip(tmp_path / "walk.mp4", truth)
    path = tmp_path / kind
    if kind.endswith(".pkl"):
        joblib.dump(wham_layout(truth), path)
    else:
        for k in (22, 23):   # GVHMR carries no SMPL hand joints
            truth.persons[1].pose_world[:, k] = np.eye(3)
            truth.persons[1].pose_cam[:, k] = np.eye(3)
        torch.save(gvhmr_layout(truth), path)
    before = _digest(path)
    out = tmp_path / "capture.glb"
    run = _engine("bake", str(path), "--glb", str(out), "--clip", str(clip), "--no-mesh")
    assert run.returncode == 0 and "Traceback" not in run.stderr, run.stderr[-2000:]
    assert "baked 1 armature(s)" in run.stdout and out.stat().st_size > 1000
    assert _digest(path) == before
