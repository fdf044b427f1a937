"""Pinned poses drive the re-solve (issue 30, deliverable 4, the pins part): poses the animator keyed
inside the range are met after the re-solve — from the CLI (``resolve --pins``, then ``bake``) and from
Review → Re-solve Range (the keys told from the bake's by their values) — the motion around them is
blended in without a pop, everything outside the range stays bit for bit, and a bad pins file is one
``error:`` line before any work, leaving every file as it was.

The bundled sample captured with the default solver, frames 60-120 solved again."""
from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from dataclasses import fields

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import conftest
from wham_blender.body import skeleton
from wham_blender.io.results import PersonResult, load

SAMPLE = conftest.REPO / "samples" / "sample.mp4"
A, B = 60, 120
PIN_FRAMES = (80, 100)        # video frames pinned (inside the range, away from its blends)
ELBOW, KNEE = skeleton.JOINT_NAMES.index("left_elbow"), skeleton.JOINT_NAMES.index("right_knee")


def cli(*args):
    return subprocess.run([sys.executable, "-m", "wham_blender", *map(str, args)], cwd=conftest.REPO,
                          capture_output=True, text=True, timeout=900)


def quat(R: np.ndarray) -> list:
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return [float(w), float(x), float(y), float(z)]


def angle_deg(R1, R2) -> float:
    return float(np.degrees(np.linalg.norm(Rotation.from_matrix(np.asarray(R1).T @ np.asarray(R2)).as_rotvec())))


@pytest.fixture(scope="module")
def captured(tmp_path_factory):
    folder = tmp_path_factory.mktemp("pins")
    base = folder / "base.npz"
    proc = cli("capture", SAMPLE, "-o", base)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return base, folder


def the_pins(results) -> dict:
    """An animator's pins on person 0: the left elbow bent 25° more at frame 80 and the pelvis moved
    6 cm sideways and 3 cm down there; the right knee bent 15° more at frame 100."""
    p = results.persons[0]
    row = {int(f): r for r, f in enumerate(p.frame_ids)}
    bend = Rotation.from_rotvec(np.radians(25) * np.array([0.0, 1.0, 0.0])).as_matrix()
    knee = Rotation.from_rotvec(np.radians(15) * np.array([1.0, 0.0, 0.0])).as_matrix()
    r80, r100 = row[PIN_FRAMES[0]], row[PIN_FRAMES[1]]
    return {"0": {str(PIN_FRAMES[0]): {"left_elbow": quat(p.pose_world[r80, ELBOW] @ bend),
                                       "trans_world": (p.trans_world[r80] + [0.06, -0.03, 0.0]).tolist()},
                  str(PIN_FRAMES[1]): {"right_knee": quat(p.pose_world[r100, KNEE] @ knee)}}}


def jumps(joints: np.ndarray) -> np.ndarray:
    """Per frame (centred on frames[1:-1]) the largest velocity jump |x_{t+1} − 2x_t + x_{t−1}| of any joint."""
    return np.linalg.norm(joints[2:] - 2 * joints[1:-1] + joints[:-2], axis=-1).max(axis=1)


def speeds(joints: np.ndarray) -> np.ndarray:
    """Per frame step the largest frame-to-frame velocity |x_{t+1} − x_t| of any joint."""
    return np.linalg.norm(joints[1:] - joints[:-1], axis=-1).max(axis=1)


def outside_identical(before: PersonResult, after: PersonResult):
    keep_p = (before.frame_ids < A) | (before.frame_ids > B)
    keep_q = (after.frame_ids < A) | (after.frame_ids > B)
    for f in fields(PersonResult):
        x, y = getattr(before, f.name), getattr(after, f.name)
        if isinstance(x, np.ndarray) and x.ndim and len(x) == len(before.frame_ids):
            assert np.array_equal(x[keep_p], y[keep_q]), f.name


@pytest.fixture(scope="module")
def pinned(captured):
    base, folder = captured
    pins = the_pins(load(base))
    path, out, plain = folder / "pins.json", folder / "pinned.npz", folder / "plain.npz"
    path.write_text(json.dumps(pins))
    proc = cli("resolve", base, "--frames", f"{A}-{B}", "--pins", path, "-o", out)
    assert proc.returncode == 0, proc.stderr[-2000:]
    proc = cli("resolve", base, "--frames", f"{A}-{B}", "-o", plain)     # the same re-solve without pins
    assert proc.returncode == 0, proc.stderr[-2000:]
    return load(base), load(out), pins, out, load(plain)


def test_cli_pins_are_met_and_blended_in(pinned):
    before, after, pins, _, plain = pinned
    q = after.persons[0]
    row = {int(f): r for r, f in enumerate(q.frame_ids)}
    errors = []
    for f, entry in pins["0"].items():
        for name, value in entry.items():
            if name == "trans_world":
                errors.append(("mm", float(np.linalg.norm(q.trans_world[row[int(f)]] - value)) * 1000))
            else:
                w, x, y, z = value
                R = Rotation.from_quat([x, y, z, w]).as_matrix()
                errors.append(("deg", angle_deg(q.pose_world[row[int(f)], skeleton.JOINT_NAMES.index(name)], R)))
    print("pins met:", errors)
    assert all(e < (1.0 if unit == "mm" else 0.5) for unit, e in errors), errors
    # FK of the pinned pose is what the file's joints say (the derived arrays follow the pins)
    J = skeleton.forward_kinematics(q.pose_world.astype(np.float64), q.rest_joints, q.trans_world.astype(np.float64))[1]
    assert np.abs(J - q.joints_world).max() < 1e-4
    outside_identical(before.persons[0], q)
    J, J0 = q.joints_world.astype(np.float64), plain.persons[0].joints_world.astype(np.float64)
    assert np.array_equal(q.frame_ids, plain.persons[0].frame_ids)
    near = np.isin(q.frame_ids[1:-1], [f for p in PIN_FRAMES for f in range(p - 9, p + 10)])
    # the jump the pins add (pinned minus the same re-solve without them) against the clip's own jumps
    added, own = float(jumps(J - J0).max()), float(np.percentile(jumps(J0), 99))
    # the pinned motion's jumps near the pins against the clip's own frame-to-frame velocity
    worst, fast = float(jumps(J)[near].max()), float(np.percentile(speeds(J0), 99))
    print(f"velocity jump the pins add {added:.4f} m/frame (clip's 99th percentile jump {own:.4f}); "
          f"largest jump near the pins {worst:.4f} (clip's 99th percentile velocity {fast:.4f})")
    assert added < own, (added, own)      # measured 0.021 vs 0.061
    assert worst < fast, (worst, fast)    # measured 0.069 (the re-solve's own there too) vs 0.151
    assert after.info["resolves"][-1]["persons"]["0"]["pins"]["pinned_frames"] == 2


def test_cli_pins_survive_the_bake(pinned, tmp_path):
    """``bake`` of the pinned file: at each pinned frame the baked bones stand where the pins say (the
    armature-space rotation of the pinned bones within 0.5°, the pelvis within 1 mm)."""
    bpy = pytest.importorskip("bpy")
    _, after, pins, out, _ = pinned
    blend = tmp_path / "pinned.blend"
    proc = cli("bake", out, "--blend", blend, "--no-mesh")
    assert proc.returncode == 0, proc.stderr[-2000:]
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    arm = next(o for o in bpy.data.objects if o.type == "ARMATURE" and o.get("wham_person") == 0)
    ground = float(next(c for c in bpy.data.collections if "wham_ground_height" in c.keys())["wham_ground_height"])
    scene = bpy.context.scene
    q = after.persons[0]
    row = {int(f): r for r, f in enumerate(q.frame_ids)}
    C = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    first = 1                                   # the bake puts video frame f at scene frame 1 + f
    worst_deg = worst_mm = 0.0
    for f, entry in pins["0"].items():
        scene.frame_set(first + int(f))
        G = skeleton.forward_kinematics(q.pose_world[row[int(f)]][None].astype(np.float64), q.rest_joints,
                                        q.trans_world[row[int(f)]][None].astype(np.float64))[0][0]
        for name, value in entry.items():
            if name == "trans_world":
                want = C @ (np.asarray(value) - [0.0, ground, 0.0])
                got = np.array(arm.matrix_world @ arm.pose.bones["pelvis"].head)
                worst_mm = max(worst_mm, float(np.linalg.norm(got - want)) * 1000)
            else:
                j = skeleton.JOINT_NAMES.index(name)
                w, x, y, z = value
                mine = Rotation.from_quat([x, y, z, w]).as_matrix()
                parent = skeleton.PARENTS[j]
                want = C @ ((G[parent] if parent >= 0 else np.eye(3)) @ mine) @ C.T @ np.array(arm.data.bones[name].matrix_local)[:3, :3]
                got = np.array(arm.pose.bones[name].matrix)[:3, :3]
                worst_deg = max(worst_deg, angle_deg(got, want))
    print(f"baked pins: {worst_deg:.4f} deg, {worst_mm:.4f} mm")
    assert worst_deg < 0.5 and worst_mm < 1.0


def digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("pins, message", [
    ({"7": {"80": {"left_elbow": [1, 0, 0, 0]}}}, "unknown person 7"),
    ({"0": {"80": {"left_elbo": [1, 0, 0, 0]}}}, "unknown joint 'left_elbo'"),
    ({"0": {"130": {"left_elbow": [1, 0, 0, 0]}}}, "frame 130 is outside the re-solved range 60-120"),
    ({"0": {"80": {"left_elbow": [1, 0, 0]}}}, "must be a quaternion"),
    ("{not json", "is not valid JSON"),
])
def test_a_bad_pins_file_is_one_line_before_any_work(captured, tmp_path, pins, message):
    base, _ = captured
    path, out = tmp_path / "pins.json", tmp_path / "never.npz"
    path.write_text(pins if isinstance(pins, str) else json.dumps(pins))
    before = digest(base), digest(path)
    proc = cli("resolve", base, "--frames", f"{A}-{B}", "--pins", path, "-o", out)
    assert proc.returncode == 1, proc.stderr
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("error: ") and message in proc.stderr, proc.stderr
    assert proc.stdout == ""                              # nothing ran, nothing was reported
    assert not out.exists() and (digest(base), digest(path)) == before




def bone_heads(arm, frames) -> np.ndarray:
    import bpy

    scene, out = bpy.context.scene, []
    for f in frames:
        scene.frame_set(int(f))
        out.append([np.array(arm.matrix_world @ arm.pose.bones[n].head) for n in skeleton.JOINT_NAMES])
    return np.array(out)


def test_keys_set_by_hand_are_pins_of_resolve_range(captured, pinned, tmp_path):
    """Review → Re-solve Range with the left elbow re-posed and the pelvis moved at frame 80 by hand (the
    keys edited on the baked armature): after it, the keys there are the animator's within 0.5° / 1 mm, the
    motion around them has no pop, and every key outside the range is as it was."""
    bpy = pytest.importorskip("bpy")
    import test_ui_support as support

    base, _ = captured
    plain = pinned[4]
    support.fresh_scene(tmp_path / "cache")
    from wham_capture.core.scene.bake import object_fcurves
    scene, props = bpy.context.scene, bpy.context.scene.wham_capture
    props.results_file, props.clip_path, props.with_mesh = str(base), str(SAMPLE), False
    assert bpy.ops.wham.bake() == {'FINISHED'}
    arm = bpy.data.objects[props.baked_armatures.split(",")[0]]
    frame = 1 + PIN_FRAMES[0]
    curves = {(fc.data_path, fc.array_index): fc for fc in object_fcurves(arm)}

    def key_at(path, n):
        fc = [curves[path, i] for i in range(n)]
        k = [next(p for p in c.keyframe_points if round(p.co.x) == frame) for c in fc]
        return k

    elbow = key_at('pose.bones["left_elbow"].rotation_quaternion', 4)
    q = np.array([k.co.y for k in elbow])
    w, x, y, z = q
    bent = Rotation.from_quat([x, y, z, w]) * Rotation.from_rotvec(np.radians(25) * np.array([1.0, 0.0, 0.0]))
    x, y, z, w = bent.as_quat()
    for k, v in zip(elbow, (w, x, y, z)):
        k.co.y = k.handle_left.y = k.handle_right.y = v
    pelvis = key_at('pose.bones["pelvis"].location', 3)
    for k, dv in zip(pelvis, (0.06, 0.0, -0.03)):
        k.co.y += dv
        k.handle_left.y, k.handle_right.y = k.co.y, k.co.y
    for fc in curves.values():
        fc.update()
    before = support.fcurve_keys(arm)
    at = int(np.flatnonzero(before['pose.bones["pelvis"].location', 0][:, 0] == frame)[0])
    want_q = np.array([before['pose.bones["left_elbow"].rotation_quaternion', i][at, 1] for i in range(4)], np.float64)
    want_loc = np.array([before['pose.bones["pelvis"].location', i][at, 1] for i in range(3)], np.float64)
    assert abs(want_q @ np.array([w, x, y, z]) / np.linalg.norm(want_q)) > 1 - 1e-6   # the edit is in the keys
    scene.use_preview_range = True
    scene.frame_preview_start, scene.frame_preview_end = 1 + A, 1 + B
    assert bpy.ops.wham.resolve_range() == {'FINISHED'}
    after = support.fcurve_keys(arm)
    for key, co in before.items():
        if key[0].startswith("pose.bones"):
            outside = (co[:, 0] < 1 + A) | (co[:, 0] > 1 + B)
            assert np.array_equal(co[outside], after[key][outside]), key
    row = int(np.flatnonzero(after['pose.bones["pelvis"].location', 0][:, 0] == frame)[0])
    got_q = np.array([after['pose.bones["left_elbow"].rotation_quaternion', i][row, 1] for i in range(4)])
    got_loc = np.array([after['pose.bones["pelvis"].location', i][row, 1] for i in range(3)])
    deg = float(np.degrees(2 * np.arccos(min(1.0, abs(got_q @ want_q) / np.linalg.norm(got_q)))))
    mm = float(np.linalg.norm(got_loc - want_loc)) * 1000
    # the rest of the pose at the pin was solved again (a key the animator left alone is no pin)
    knee = np.array([after['pose.bones["right_knee"].rotation_quaternion', i][row, 1] for i in range(4)])
    knee0 = np.array([before['pose.bones["right_knee"].rotation_quaternion', i][row, 1] for i in range(4)])
    print(f"Re-solve Range pins: {deg:.5f} deg, {mm:.5f} mm; right knee re-solved by "
          f"{np.degrees(2 * np.arccos(min(1.0, abs(knee @ knee0)))):.3f} deg")
    assert deg < 0.5 and mm < 1.0
    assert not np.array_equal(knee, knee0)
    # no pop: the baked motion around the pin, against the same re-solve without pins
    frames = np.arange(1 + A - 2, 1 + B + 3)
    J = bone_heads(arm, frames)
    p0 = plain.persons[0]
    ground = float(bpy.data.collections[arm.users_collection[0].name].get("wham_ground_height", 0.0))
    rows0 = np.searchsorted(p0.frame_ids, frames - 1)
    C = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    J0 = (p0.joints_world[rows0].astype(np.float64) - [0.0, ground, 0.0]) @ C.T
    near = np.isin(frames[1:-1], range(frame - 9, frame + 10))
    added, own = float(jumps(J - J0).max()), float(np.percentile(jumps(J0), 99))
    worst, fast = float(jumps(J)[near].max()), float(np.percentile(speeds(J0), 99))
    print(f"baked: jump the pins add {added:.4f} (the re-solve's own 99th percentile {own:.4f}); largest jump "
          f"near the pin {worst:.4f} (99th percentile velocity {fast:.4f})")
    assert added < own and worst < fast


def test_root_bone_mode_pins_the_pelvis_where_the_root_was_moved(captured, tmp_path):
    """Root-bone mode: moving the root key by hand at frame 80 moves the whole body; after Re-solve Range
    the pelvis stands where that edit put it (within 1 mm), though the root itself is solved again."""
    bpy = pytest.importorskip("bpy")
    import test_ui_support as support

    base, _ = captured
    support.fresh_scene(tmp_path / "cache")
    from wham_capture.core.scene.bake import object_fcurves

    scene, props = bpy.context.scene, bpy.context.scene.wham_capture
    props.results_file, props.clip_path, props.with_mesh, props.root_mode = str(base), str(SAMPLE), False, 'root_bone'
    assert bpy.ops.wham.bake() == {'FINISHED'}
    arm = bpy.data.objects[props.baked_armatures.split(",")[0]]
    frame = 1 + PIN_FRAMES[0]
    for fc in object_fcurves(arm):
        if fc.data_path == 'pose.bones["root"].location' and fc.array_index == 0:
            k = next(p for p in fc.keyframe_points if round(p.co.x) == frame)
            k.co.y += 0.08
            k.handle_left.y = k.handle_right.y = k.co.y
            fc.update()
            edited = float(k.co.y)
    root_x = next(fc for fc in object_fcurves(arm) if fc.data_path == 'pose.bones["root"].location'
                  and fc.array_index == 0)
    scene.frame_set(frame)
    want = np.array(arm.matrix_world @ arm.pose.bones["pelvis"].head)
    want_rot = np.array(arm.pose.bones["pelvis"].matrix)[:3, :3]
    scene.use_preview_range = True
    scene.frame_preview_start, scene.frame_preview_end = 1 + A, 1 + B
    assert bpy.ops.wham.resolve_range() == {'FINISHED'}
    scene.frame_set(frame)
    got = np.array(arm.matrix_world @ arm.pose.bones["pelvis"].head)
    got_rot = np.array(arm.pose.bones["pelvis"].matrix)[:3, :3]
    mm, deg = float(np.linalg.norm(got - want)) * 1000, angle_deg(got_rot, want_rot)
    moved = abs(root_x.evaluate(frame) - edited)
    print(f"root-bone mode pin: pelvis {mm:.4f} mm, {deg:.4f} deg from the edit; the root key re-solved by "
          f"{moved * 1000:.1f} mm")
    assert mm < 1.0 and deg < 0.5
    assert moved > 1e-3                      # the root itself was solved again (smoothed), the pelvis kept
