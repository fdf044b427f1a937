"""Gravity from the footage's vertical lines (camera/vertical.py, issue 27): synthetic scenes of
vertical edges among floor lines seen by a turning and travelling camera, drawn segments on an
image with people masked, and the gates that refuse a direction the lines do not fix."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from wham_blender.camera import vertical

K = np.array([[420.0, 0.0, 320.0], [0.0, 420.0, 180.0], [0.0, 0.0, 1.0]])
W, H = 640, 360


def look(yaw_deg: float, pitch_deg: float, roll_deg: float = 0.0) -> np.ndarray:
    """World-to-camera rotation (OpenCV camera axes) of a camera in a y-up world looking along +z."""
    base = np.diag([1.0, -1.0, 1.0])          # world y up -> camera y down
    turn = Rotation.from_euler("yxz", [yaw_deg, -pitch_deg, roll_deg], degrees=True).as_matrix()
    return base @ turn.T


def project(points, R, C):
    cam = (points - C) @ R.T
    uv = cam @ K.T
    return uv[:, :2] / uv[:, 2:3], cam[:, 2]


def scene_segments(cam_R, centres, rng, noise_px=0.3, n_vertical=30, n_floor=40):
    """(N, 5) segments (row, x0 y0 x1 y1) of vertical poles and floor lines seen in every frame."""
    xs = rng.uniform(-6, 6, n_vertical)
    zs = rng.uniform(6, 14, n_vertical)
    poles = [(np.array([x, 0.0, z]), np.array([x, rng.uniform(1.5, 4.0), z])) for x, z in zip(xs, zs)]
    floor = []
    for _ in range(n_floor):   # floor seams along x and along z
        x, z = rng.uniform(-5, 5), rng.uniform(5, 12)
        a = np.array([x, 0.0, z])
        b = a + (np.array([rng.uniform(1, 3), 0, 0]) if rng.random() < 0.5 else np.array([0, 0, rng.uniform(1, 3)]))
        floor.append((a, b))
    rows = []
    for t, (R, C) in enumerate(zip(cam_R, centres)):
        for a, b in poles + floor:   # the part of each line inside the frame
            uv, z = project(a + np.linspace(0, 1, 60)[:, None] * (b - a), R, C)
            inside = np.flatnonzero((z > 0.5) & (0 <= uv[:, 0]) & (uv[:, 0] < W) & (0 <= uv[:, 1]) & (uv[:, 1] < H))
            if len(inside) < 2 or np.linalg.norm(uv[inside[-1]] - uv[inside[0]]) < 25:
                continue
            ends = uv[[inside[0], inside[-1]]] + rng.normal(0, noise_px, (2, 2))
            rows.append([t, *ends.ravel()])
    return np.asarray(rows, np.float32)


def angle_to_down(d) -> float:
    return float(np.degrees(np.arccos(np.clip(d @ np.array([0.0, -1.0, 0.0]), -1, 1))))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_travelling_pitched_camera_gives_gravity(seed):
    rng = np.random.default_rng(seed)
    T = 40
    cam_R = np.stack([look(-10 + 0.5 * t, 12.0 + 0.1 * t, 1.5) for t in range(T)])
    centres = np.stack([np.array([0.05 * t, 1.6 + 0.01 * t, 0.0]) for t in range(T)])
    seg = scene_segments(cam_R, centres, rng)
    d, info = vertical.down_from_lines(seg[(seg[:, 0] % 5) == 0], cam_R, K)
    assert info["used"], info
    assert angle_to_down(d) < 0.3, (angle_to_down(d), info)     # 0.01-0.12° measured
    assert 10.0 < info["tilt_from_first_frame_deg"] < 15.0      # the first camera looks 12° down, rolled 1.5°


def test_a_line_seen_again_by_a_turning_camera_counts_once():
    """A panning camera sees one floor seam in every frame with the same plane; 30 such repeats must
    not outvote a handful of real verticals (they would, counted by length)."""
    rng = np.random.default_rng(3)
    T = 30
    cam_R = np.stack([look(-5 + 0.3 * t, 15.0) for t in range(T)])
    centres = np.zeros((T, 3)) + [0.0, 2.3, 0.0]
    seg = scene_segments(cam_R, centres, rng, n_vertical=25, n_floor=60)
    d, info = vertical.down_from_lines(seg, cam_R, K)
    assert info["used"] and angle_to_down(d) < 0.3, (info, d)
    assert info["distinct_lines"] < 0.5 * info["inliers"]


def test_no_direction_from_floor_lines_alone_or_too_few_lines():
    rng = np.random.default_rng(4)
    cam_R = np.stack([look(0.4 * t, 10.0) for t in range(20)])
    centres = np.stack([np.array([0.1 * t, 1.5, 0.0]) for t in range(20)])
    floor_only = scene_segments(cam_R, centres, rng, n_vertical=0, n_floor=60)
    d, info = vertical.down_from_lines(floor_only, cam_R, K)
    assert d is None and not info["used"]
    # three poles seen from one place (a camera on a tripod turning) are three lines, however many frames
    few = scene_segments(cam_R, np.zeros((20, 3)) + [0.0, 1.5, 0.0], rng, n_vertical=3, n_floor=0)
    d, info = vertical.down_from_lines(few, cam_R, K)
    assert d is None and not info["used"] and info["distinct_lines"] < 6   # 4.3 measured
    assert vertical.down_from_lines(None, cam_R, K) == (None, {"used": False, "reason": "no line segments"})


def test_segments_touching_a_masked_person_are_dropped():
    import cv2

    img = np.full((H, W), 40, np.uint8)
    for x in (60, 200, 420, 560):
        cv2.line(img, (x, 40), (x, 300), 220, 2)
    ignore = np.zeros((H, W), bool)
    ignore[:, 180:240] = True                         # a person over the pole at x = 200
    detector = vertical.line_detector()
    kept = vertical.frame_segments(detector, img, ignore, 0.03 * W)
    everything = vertical.frame_segments(detector, img, None, 0.03 * W)
    xs = lambda s: np.round((s[:, 0] + s[:, 2]) / 2 / 20) * 20  # noqa: E731
    assert set(np.unique(xs(everything))) >= {60, 200, 420, 560}
    assert 200 not in set(np.unique(xs(kept))) and {60, 420, 560} <= set(np.unique(xs(kept)))
    # the mask is tested, not painted: its own edges give no segments
    assert len(vertical.frame_segments(detector, np.full((H, W), 40, np.uint8), ignore, 0.03 * W)) == 0


def test_long_clips_keep_at_most_the_frame_budget():
    s = vertical.VerticalSettings()
    assert sum(vertical.sampled(r, 100, s) for r in range(100)) == 20            # every 5th
    assert sum(vertical.sampled(r, 3000, s) for r in range(3000)) <= s.max_frames


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_focal_length_from_vertical_and_horizontal_vanishing_points(seed):
    """Poles and floor seams seen by a pitched, travelling camera: the focal length under which
    the vertical vanishing point is at right angles to the horizontal ones is the camera's."""
    rng = np.random.default_rng(seed)
    T = 40
    cam_R = np.stack([look(-10 + 0.5 * t, 12.0 + 0.1 * t, 1.5) for t in range(T)])
    centres = np.stack([np.array([0.05 * t, 1.6, 0.0]) for t in range(T)])
    seg = scene_segments(cam_R, centres, rng, n_vertical=30, n_floor=60)
    f, info = vertical.manhattan_focal(seg[(seg[:, 0] % 4) == 0], K[:2, 2])
    assert info["used"], info
    assert abs(f / K[0, 0] - 1) < 0.03, (f, info)                # 420-424 px measured for 420


def test_only_vanishing_points_across_the_principal_point_can_be_perpendicular():
    """A pitched camera's vertical and horizontal vanishing points lie on opposite sides of the
    principal point; a point on the vertical one's side is no horizontal VP under any focal length."""
    c = K[:2, 2]
    for pitch in (8.0, -8.0, 25.0):   # looking down, up, steeply down
        R = look(15.0, pitch, 2.0)
        v = K @ R @ np.array([0.0, -1.0, 0.0])                 # the vertical VP (homogeneous)
        for d in ([1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, -1.0]):
            h = K @ R @ np.asarray(d)                           # horizontal directions
            assert vertical.can_be_perpendicular(v, h, c) and vertical.can_be_perpendicular(-3.0 * v, h, c)
            # the same point mirrored through c, onto the vertical VP's side (scale-free: any sign)
            p = h / h[2]
            mirrored = np.r_[2 * c - p[:2], 1.0]
            assert not vertical.can_be_perpendicular(v, mirrored, c)
            assert not vertical.can_be_perpendicular(v, -mirrored, c)


def test_no_focal_length_from_a_level_camera():
    """A level camera sees the verticals parallel: their vanishing point is at infinity under any
    focal length, so the right angles say nothing about it."""
    rng = np.random.default_rng(5)
    cam_R = np.stack([look(-10 + 0.5 * t, 0.0) for t in range(30)])
    centres = np.stack([np.array([0.05 * t, 1.0, 0.0]) for t in range(30)])
    seg = scene_segments(cam_R, centres, rng, noise_px=0.0, n_vertical=30, n_floor=60)
    f, info = vertical.manhattan_focal(seg, K[:2, 2])
    assert f is None and not info["used"], info
    assert vertical.manhattan_focal(None, K[:2, 2])[0] is None


def test_a_gyro_camera_takes_the_footage_s_lines():
    """A gyro log keeps its own rotations and takes the footage's travel and line segments (its
    gravity where the log has no accelerometer); an accelerometer's gravity wins in the world stage."""
    from wham_blender.camera.footage import with_travel
    from wham_blender.camera.motion import CameraMotion

    T = 12
    R = np.repeat(np.eye(3)[None], T, axis=0)
    seg = np.array([[0, 10, 10, 10, 200], [5, 50, 10, 52, 200]], np.float32)
    seen = CameraMotion(cam_R=R, cam_angvel=np.zeros((T, 6)), source="footage", intrinsics=K, fps=30.0,
                        line_segments=seg)
    gyro = CameraMotion(cam_R=R, cam_angvel=np.zeros((T, 6)), source="gyro", intrinsics=K, fps=30.0)
    assert np.array_equal(with_travel(gyro, seen).line_segments, seg)
    other = CameraMotion(cam_R=R[:5], cam_angvel=np.zeros((5, 6)), source="gyro", intrinsics=K, fps=30.0)
    assert with_travel(other, seen).line_segments is None          # other frames: not its lines


def test_the_camera_file_keeps_the_lines(tmp_path):
    from wham_blender.camera.motion import CameraMotion

    seg = np.array([[0, 1.5, 2.5, 3.5, 4.5]], np.float32)
    R = np.repeat(np.eye(3)[None], 3, axis=0)
    cam = CameraMotion(cam_R=R, cam_angvel=np.zeros((3, 6)), source="footage", intrinsics=K, fps=30.0,
                       line_segments=seg)
    back = CameraMotion.load(cam.save(tmp_path / "cam.npz"))
    assert np.array_equal(back.line_segments, seg)
    plain = CameraMotion.load(CameraMotion(cam_R=R, cam_angvel=np.zeros((3, 6)), source="static", intrinsics=K,
                                           fps=30.0).save(tmp_path / "plain.npz"))
    assert plain.line_segments is None
    from wham_blender.errors import InputError

    bad = CameraMotion(cam_R=R, cam_angvel=np.zeros((3, 6)), source="footage", intrinsics=K, fps=30.0,
                       line_segments=np.zeros((2, 4), np.float32))
    with pytest.raises(InputError, match="line_segments"):
        CameraMotion.load(bad.save(tmp_path / "bad.npz"))
