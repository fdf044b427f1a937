"""The SMPL path: rest pose from the user's model and the clip's mean betas, mesh with beta shape keys.

Uses the synthetic stand-in model in ../shared/golden (skips when ../shared is absent).
"""
from __future__ import annotations

import shutil

import numpy as np
import pytest

import conftest
from test_bake_data import walk_results

bpy = pytest.importorskip("bpy")
pkg = conftest.load_extension()
from wham_capture.core.capture import bake_file  # noqa: E402
from wham_capture.core.scene import coords  # noqa: E402
from wham_capture.wham_blender.body import smpl as body_model  # noqa: E402
from wham_capture.wham_blender.body import skeleton  # noqa: E402


pytestmark = pytest.mark.usefixtures("empty_scene")


@pytest.fixture(scope="module")
def smpl_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("smpl")
    shutil.copy(conftest.shared_path("golden", "smpl_synthetic.npz"), folder / "SMPL_NEUTRAL.npz")
    return folder


def shaped_walk():
    res = walk_results(gap=None)
    rng = np.random.default_rng(3)
    p = res.persons[1]
    p.betas[:] = (rng.normal(size=10) + 0.05 * rng.normal(size=(p.n_frames, 10))).astype(np.float32)
    return res


def test_smpl_rest_pose_mesh_and_shape_keys(smpl_dir):
    res = shaped_walk()
    cap = bake_file.bake_results(res, bake_file.BakeSettings(smpl_dir=str(smpl_dir)))
    arm, mesh = bpy.data.objects[cap.armature_names[0]], bpy.data.objects[cap.mesh_names[0]]
    data = body_model.load_smpl(smpl_dir / "SMPL_NEUTRAL.npz")
    betas = res.persons[1].betas.astype(np.float64).mean(axis=0)
    joints = body_model.rest_joints(data, betas).astype(np.float64)            # pelvis at origin
    heads = np.array([np.array(arm.data.bones[n].head_local) for n in skeleton.JOINT_NAMES])
    lift = heads[0, 2]
    np.testing.assert_allclose(heads, coords.points_to_blender(joints) + [0, 0, lift], atol=1e-5)
    assert arm["wham_rest_source"] == "smpl"
    keys = mesh.data.shape_keys.key_blocks
    assert [k.name for k in keys] == ["Basis"] + [f"beta_{i:02d}" for i in range(10)]
    np.testing.assert_allclose([k.value for k in keys[1:]], betas, atol=1e-6)
    assert len(mesh.data.vertices) == data.num_vertices and len(mesh.vertex_groups) == 24
    # The shaped rest mesh, regressed with the model's J_regressor, lands on the bones.
    n = len(mesh.data.vertices)
    basis = np.empty(n * 3, np.float32)
    keys[0].data.foreach_get("co", basis)
    shaped = basis.reshape(n, 3).astype(np.float64)
    for k, key in enumerate(keys[1:]):
        co = np.empty(n * 3, np.float32)
        key.data.foreach_get("co", co)
        shaped += betas[k] * (co.reshape(n, 3) - basis.reshape(n, 3))
    np.testing.assert_allclose(data.J_regressor.astype(np.float64) @ shaped, heads, atol=1e-4)


def test_smpl_bones_follow_the_world_motion(smpl_dir):
    res = shaped_walk()
    cap = bake_file.bake_results(res, bake_file.BakeSettings(smpl_dir=str(smpl_dir), with_mesh=False))
    arm = bpy.data.objects[cap.armature_names[0]]
    data = body_model.load_smpl(smpl_dir / "SMPL_NEUTRAL.npz")
    p = res.persons[1]
    rest = body_model.rest_joints(data, p.betas.astype(np.float64).mean(axis=0)).astype(np.float64)
    _, pos = skeleton.forward_kinematics(p.pose_world, rest, p.trans_world)
    pos[..., 1] -= cap.ground_height
    for row in (0, 30):
        bpy.context.scene.frame_set(1 + row)
        got = np.array([np.array(arm.pose.bones[n].head) for n in skeleton.JOINT_NAMES])
        np.testing.assert_allclose(got, coords.points_to_blender(pos[row]), atol=1e-4)


def test_default_mesh_is_skinned_to_every_bone():
    cap = bake_file.bake_results(walk_results(), bake_file.BakeSettings())
    mesh = bpy.data.objects[cap.mesh_names[0]]
    arm = bpy.data.objects[cap.armature_names[0]]
    assert mesh.parent == arm and mesh.modifiers["Armature"].object == arm
    assert sorted(g.name for g in mesh.vertex_groups) == sorted(skeleton.JOINT_NAMES)
    # Skinning follows the bones: the evaluated mesh near the left wrist moves with it.
    bpy.context.scene.frame_set(10)
    dg = bpy.context.evaluated_depsgraph_get()
    verts = np.array([v.co for v in mesh.evaluated_get(dg).data.vertices])
    wrist = np.array(arm.pose.bones["left_wrist"].head)
    assert np.linalg.norm(verts - wrist, axis=1).min() < 0.06
    assert verts[:, 2].min() > -0.03          # the body does not sink into the floor
