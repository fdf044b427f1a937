"""The default body: MakeHuman's CC0 mesh (from the installed ``anny`` wheel) skinned to the
default skeleton and fitted to the solved bone lengths, with a material; capsules only without anny."""
from __future__ import annotations

import numpy as np
import pytest

import conftest
from test_bake_data import walk_results

bpy = pytest.importorskip("bpy")
pkg = conftest.load_extension()
from wham_capture.core.scene import armature  # noqa: E402
from wham_capture.core.capture import bake_file, body_mesh  # noqa: E402
from wham_capture.wham_blender.body import skeleton  # noqa: E402

pytestmark = pytest.mark.usefixtures("empty_scene")


def _needs_anny():
    if body_mesh.anny_data_dir() is None:
        pytest.skip(f"the MakeHuman mesh comes from the PyPI package anny ({body_mesh.ANNY_HINT})")


def world_vertices(obj):
    dg = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(dg)
    co = np.empty(3 * len(ev.data.vertices), dtype=np.float32)
    ev.data.vertices.foreach_get("co", co)
    return co.reshape(-1, 3) @ np.array(obj.matrix_world)[:3, :3].T + np.array(obj.matrix_world)[:3, 3]


@pytest.mark.parametrize("height", [1.55, 1.90])
def test_makehuman_body_is_fitted_to_the_solved_skeleton(height):
    _needs_anny()
    res = walk_results(gap=None)
    person = res.persons[1]
    person.rest_joints = skeleton.default_rest_joints(height=height)
    cap = bake_file.bake_results(res, bake_file.BakeSettings(with_contacts=False, with_trajectory=False))
    body = bpy.data.objects[cap.mesh_names[0]]
    arm = bpy.data.objects[cap.armature_names[0]]
    assert len(body.data.vertices) == 13524 and len(body.vertex_groups) == 24
    assert [m.name for m in body.data.materials] == ["WHAM body"]
    rest = armature.rest_skeleton(person)
    arm.data.pose_position = "REST"
    v = world_vertices(body)
    arm.data.pose_position = "POSE"
    # Standing on the floor, as tall as the skeleton's head (the head bone's tail is its crown).
    assert abs(v[:, 2].min()) < 0.03, v[:, 2].min()                       # measured −1.5 / −1.8 cm
    top = rest.tails[skeleton.JOINT_NAMES.index("head"), 2]
    assert abs(v[:, 2].max() - top) / top < 0.03, (v[:, 2].max(), top)      # measured 1.0 %
    # Hands at the skeleton's hands (T-pose arm span).
    wrist = rest.heads[skeleton.JOINT_NAMES.index("left_wrist")]
    assert 0.1 < v[:, 0].max() - wrist[0] < 0.25                          # the hand: measured 0.15 / 0.19 m
    # Posed, the skin follows its bones: shin vertices stay by the shin.
    bpy.context.scene.frame_set(cap.frame_range[0] + 12)
    posed = world_vertices(body)
    knee, ankle = (np.array(arm.matrix_world @ arm.pose.bones[n].head) for n in ("left_knee", "left_ankle"))
    shin = np.flatnonzero(np.array([max(((g.group, g.weight) for g in vx.groups), key=lambda t: t[1])[0] ==
                                    body.vertex_groups["left_knee"].index for vx in body.data.vertices]))
    seg = ankle - knee
    t = np.clip((posed[shin] - knee) @ seg / (seg @ seg), 0, 1)
    dist = np.linalg.norm(posed[shin] - (knee + t[:, None] * seg), axis=1)
    assert np.median(dist) < 0.065, np.median(dist)                        # measured 4.1 / 5.0 cm


def test_capsules_remain_as_the_fallback_body():
    rest = armature.rest_skeleton(walk_results(gap=None).persons[1])
    verts, faces, weights = body_mesh.capsule_body(rest)
    assert weights.shape == (len(verts), 24) and faces.shape[1] == 3
