"""Synthetic captures for the bake/export tests and bench/bake.py (plus checks of the generator).

``walk_results`` makes a person walking along the results world's +x with alternating planted
feet (contacts computed from the synthetic foot heights), a tracking gap, a slowly panning
camera, and optionally a second person. ``write_clip`` renders the same motion as a stick figure
with OpenCV through the results' own camera, so a bake overlaid on the clip can be checked.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from wham_blender.io import results as results_mod
from wham_blender.body import skeleton

GROUND_Y = 0.12   # the synthetic world's floor height (y-up); baking must move it to z = 0


def _rx(deg):
    return Rotation.from_euler("x", np.asarray(deg)[:, None], degrees=True).as_matrix()


def walk_pose(n: int, fps: float = 30.0, heading_deg: float = 90.0, phase: float = 0.0) -> np.ndarray:
    """(n, 24, 3, 3) local rotations of a walk cycle (1 Hz), root facing ``heading_deg`` about y."""
    t = np.arange(n) / fps
    s = np.sin(2 * np.pi * t + phase)
    pose = np.tile(np.eye(3), (n, 24, 1, 1))
    pose[:, 0] = Rotation.from_euler("y", (np.full(n, heading_deg) + 5 * s)[:, None], degrees=True).as_matrix()
    # Canonical +x is the body's left, so a negative x rotation swings a leg forward.
    pose[:, 1] = _rx(-25 * s)
    pose[:, 2] = _rx(25 * s)
    pose[:, 4] = _rx(30 * np.clip(-np.cos(2 * np.pi * t + phase), 0, None))
    pose[:, 5] = _rx(30 * np.clip(np.cos(2 * np.pi * t + phase), 0, None))
    pose[:, 16] = Rotation.from_euler("zx", np.stack([np.full(n, -70.0), 20 * s], 1), degrees=True).as_matrix()
    pose[:, 17] = Rotation.from_euler("zx", np.stack([np.full(n, 70.0), -20 * s], 1), degrees=True).as_matrix()
    pose[:, 18] = Rotation.from_euler("y", np.full((n, 1), 20.0), degrees=True).as_matrix()
    return pose


def _sites(pose, trans, rest):
    rot, pos = skeleton.forward_kinematics(pose, rest, trans)
    parents = list(skeleton.SITE_PARENTS.values())
    offsets = skeleton.default_sites() - skeleton.default_rest_joints()[parents]
    return pos[:, parents] + np.einsum("fsij,sj->fsi", rot[:, parents], offsets)


def make_person(track_id: int, n_frames: int, fps: float, cam_R: np.ndarray, cam_pos: np.ndarray,
                start_x: float = -1.0, z: float = 0.0, gap: tuple[int, int] | None = (20, 25),
                phase: float = 0.0) -> results_mod.PersonResult:
    """A walking person; frames in ``gap`` (start, stop) are untracked."""
    pose = walk_pose(n_frames, fps, phase=phase)
    rest = skeleton.default_rest_joints()
    trans = np.zeros((n_frames, 3))
    trans[:, 0] = start_x + 1.2 * np.arange(n_frames) / fps
    trans[:, 2] = z
    lowest = _sites(pose, trans, rest)[..., 1].min(axis=1)
    trans[:, 1] = GROUND_Y - lowest          # the lower foot touches the floor every frame
    sites = _sites(pose, trans, rest)
    contact = (sites[..., 1] < GROUND_Y + 0.02).astype(np.float32)
    ids = np.arange(n_frames)
    if gap is not None:
        ids = ids[(ids < gap[0]) | (ids >= gap[1])]
    R = cam_R[ids]
    pose_cam = pose[ids].copy()
    pose_cam[:, 0] = R @ pose[ids, 0]
    trans_cam = np.einsum("fij,fj->fi", R, trans[ids] - cam_pos[ids])
    return results_mod.PersonResult(
        track_id=track_id, frame_ids=ids.astype(np.int64), pose_cam=pose_cam.astype(np.float32),
        pose_world=pose[ids].astype(np.float32), betas=np.zeros((len(ids), 10), np.float32),
        trans_cam=trans_cam.astype(np.float32), trans_world=trans[ids].astype(np.float32),
        contact=contact[ids], model="synthetic")


def camera_track(n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera rotations (T, 3, 3) and centres (T, 3): 4 m back, panning 10° about y."""
    base = np.diag([1.0, -1.0, -1.0])     # OpenCV camera looking down the world's −z
    pan = Rotation.from_euler("y", np.linspace(-5, 5, n_frames)[:, None], degrees=True).as_matrix()
    c2w = pan @ base
    centres = np.tile([0.0, 1.3 + GROUND_Y, 4.5], (n_frames, 1))
    return np.swapaxes(c2w, 1, 2), centres


def walk_results(n_frames: int = 48, fps: float = 30.0, width: int = 320, height: int = 240,
                 two_people: bool = False, with_cam_position: bool = True, video_path: str = "",
                 gap: tuple[int, int] | None = (20, 25)) -> results_mod.Results:
    """A complete, valid Results of a synthetic walk."""
    cam_R, centres = camera_track(n_frames)
    f = 0.9 * width
    K = np.array([[f, 0, width / 2 + 6], [0, f, height / 2 - 4], [0, 0, 1]], dtype=np.float32)
    persons = {1: make_person(1, n_frames, fps, cam_R, centres, gap=gap)}
    if two_people:
        persons[2] = make_person(2, n_frames, fps, cam_R, centres, start_x=-0.5, z=-1.5, gap=None, phase=1.0)
    return results_mod.Results(
        fps=fps, n_frames=n_frames, width=width, height=height, intrinsics=K,
        cam_R=cam_R.astype(np.float32), cam_angvel=np.zeros((n_frames, 6), np.float32),
        camera_source="truth", persons=persons,
        cam_position=centres.astype(np.float32) if with_cam_position else None, video_path=video_path)


def write_clip(path: Path, results: results_mod.Results) -> Path:
    """Render the results as a stick-figure .mp4 (mp4v) through their own camera."""
    import cv2

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), results.fps,
                             (results.width, results.height))
    K = results.intrinsics.astype(np.float64)
    rest = skeleton.default_rest_joints()
    centres = results.cam_position if results.cam_position is not None else camera_track(results.n_frames)[1]
    for t in range(results.n_frames):
        img = np.full((results.height, results.width, 3), 60, np.uint8)
        cv2.line(img, (0, results.height * 2 // 3), (results.width, results.height * 2 // 3), (90, 90, 90), 1)
        cv2.putText(img, f"{t}", (5, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1)
        for person in results.persons.values():
            rows = np.flatnonzero(person.frame_ids == t)
            if not rows.size:
                continue
            r = rows[0]
            _, joints = skeleton.forward_kinematics(person.pose_world[r], rest, person.trans_world[r])
            cam = (joints - centres[t]) @ results.cam_R[t].T
            uv = cam[:, :2] / cam[:, 2:] * K[0, 0] + K[:2, 2]
            for j, p in enumerate(skeleton.PARENTS):
                if p >= 0:
                    cv2.line(img, tuple(int(v) for v in uv[p]), tuple(int(v) for v in uv[j]), (0, 220, 255), 2)
        writer.write(img)
    writer.release()
    return path


def test_walk_results_follow_the_contract(tmp_path):
    res = walk_results(two_people=True)
    loaded = results_mod.load(res.save(tmp_path / "walk.npz"))
    assert sorted(loaded.persons) == [1, 2]
    assert loaded.persons[1].n_frames == 43          # 48 frames minus the 5-frame gap
    assert 0 < loaded.persons[1].contact.mean() < 1   # both planted and swinging frames


def test_walk_person_is_consistent_with_its_camera():
    res = walk_results(with_cam_position=True)
    p = res.persons[1]
    R, c = res.cam_R[p.frame_ids], res.cam_position[p.frame_ids]
    recon = np.einsum("fij,fj->fi", R.astype(np.float64), p.trans_world - c)
    np.testing.assert_allclose(recon, p.trans_cam, atol=1e-4)
