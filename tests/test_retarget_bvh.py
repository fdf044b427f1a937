"""BVH reading: the real CMU files, rotation-order semantics and malformed input."""
from __future__ import annotations

import csv

import numpy as np
import pytest

from conftest import shared_path
from wham_blender.io import bvh
from wham_blender.errors import InputError, MissingAssetError

TINY = """HIERARCHY
ROOT Root
{{
    OFFSET 0 0 0
    CHANNELS 6 Xposition Yposition Zposition {order}
    JOINT Child
    {{
        OFFSET 100 0 0
        CHANNELS 3 Zrotation Yrotation Xrotation
        End Site
        {{
            OFFSET 0 50 0
        }}
    }}
}}
MOTION
Frames: {n}
Frame Time: 0.033333
{rows}
"""


def write_tiny(tmp_path, rows, order="Zrotation Xrotation Yrotation", n=None, name="tiny.bvh"):
    text = TINY.format(order=order, n=len(rows) if n is None else n, rows="\n".join(rows))
    path = tmp_path / name
    path.write_text(text)
    return path


def test_reads_real_cmu_clip_with_declared_frames():
    path = shared_path("data", "cmu", "007", "007_01.bvh")
    clip = bvh.read_bvh(path)
    with open(shared_path("data", "cmu", "cmu_motion_list.csv")) as fh:
        rows = {(r["Subject"], r["Trial #"]): r["Frames 60fps"] for r in csv.DictReader(fh)}
    assert clip.n_frames == int(rows[("7", "1")])
    assert clip.frames.shape == (clip.n_frames, sum(len(c) for c in clip.channels))
    assert abs(clip.fps - 60.0) < 0.01
    assert clip.names[0] == "RL_BoneRoot" and "CC_Base_L_Thigh" in clip.names
    assert clip.parents[0] == -1 and np.all(clip.parents[1:] < np.arange(1, len(clip.names)))
    # Centimetres → metres: the hip sits about a metre above the root.
    hip = clip.index("CC_Base_Hip")
    assert 0.9 < np.linalg.norm(clip.offsets[hip]) < 1.2
    rot, pos = bvh.forward_kinematics(clip)
    assert rot.shape == (clip.n_frames, len(clip.names), 3, 3)
    assert np.allclose(rot[5] @ np.swapaxes(rot[5], -1, -2), np.eye(3), atol=1e-9)
    # Bone lengths are rigid over time.
    knee, calf = clip.index("CC_Base_L_Thigh"), clip.index("CC_Base_L_Calf")
    length = np.linalg.norm(pos[:, calf] - pos[:, knee], axis=1)
    assert np.ptp(length) < 1e-9 and 0.3 < length[0] < 0.6


def test_rotation_channels_apply_in_listed_order(tmp_path):
    # Root turned by Z 90° then X 90° (R = Rz · Rx): the child's +x offset ends on +y.
    # The reverse order (Rx · Rz) would put it on +z.
    path = write_tiny(tmp_path, ["0 0 0 90 90 0 0 0 0"])
    clip = bvh.read_bvh(path)
    _, pos = bvh.forward_kinematics(clip)
    assert np.allclose(pos[0, 1], [0.0, 1.0, 0.0], atol=1e-9)
    path = write_tiny(tmp_path, ["0 0 0 90 90 0 0 0 0"], order="Xrotation Zrotation Yrotation", name="b.bvh")
    _, pos = bvh.forward_kinematics(bvh.read_bvh(path))
    assert np.allclose(pos[0, 1], [0.0, 0.0, 1.0], atol=1e-9)


def test_position_channels_are_scaled_and_end_sites_kept(tmp_path):
    clip = bvh.read_bvh(write_tiny(tmp_path, ["10 20 30 0 0 0 0 0 0", "0 0 0 0 0 0 0 0 0"]))
    _, pos = bvh.forward_kinematics(clip)
    assert np.allclose(pos[0, 0], [0.1, 0.2, 0.3])
    assert np.allclose(pos[0, 1], [1.1, 0.2, 0.3])
    assert np.allclose(clip.end_sites[1], [0.0, 0.5, 0.0]) and np.all(np.isnan(clip.end_sites[0]))


@pytest.mark.parametrize("rows,n,needle", [
    (["0 0 0 0 0 0 0 0"], None, "line 19: frame 0 has 8 values"),
    (["0 0 0 0 abc 0 0 0 0"], None, "line 19: frame 0: 'abc' is not a number"),
    (["0 0 0 0 0 0 0 0 0"], 3, "declares 3 frames but holds 1"),
    (["0 0 0 0 0 0 0 0 0", "0 0 0 0 0 0 0 0 0"], 1, "line 20: the file declares 1 frames but holds more"),
    (["0 0 0 0 nan 0 0 0 0"], None, "NaN"),
])
def test_malformed_motion_names_the_line(tmp_path, rows, n, needle):
    path = write_tiny(tmp_path, rows, n=n)
    with pytest.raises(bvh.InputError) as err:
        bvh.read_bvh(path)
    assert needle in str(err.value) and str(path) in str(err.value)


def test_malformed_hierarchy(tmp_path):
    good = TINY.format(order="Zrotation Xrotation Yrotation", n=1, rows="0 0 0 0 0 0 0 0 0")
    cases = {
        "CHANNELS 3 Zrotation Yrotation Xrotation": ("CHANNELS 3 Zrotation Yrotation Wrotation", "line 9: unknown channel 'Wrotation'"),
        "MOTION": ("MOVES", "expected 'MOTION'"),
        "OFFSET 100 0 0": ("OFFSET 100 zero 0", "line 8: expected a number"),
        "HIERARCHY": ("HIERARCHIES", "line 1: expected 'HIERARCHY'"),
    }
    for old, (new, needle) in cases.items():
        path = tmp_path / "bad.bvh"
        path.write_text(good.replace(old, new, 1))
        with pytest.raises(InputError, match=needle):
            bvh.read_bvh(path)
    path = tmp_path / "cut.bvh"
    path.write_text(good.split("MOTION")[0][:-40])
    with pytest.raises(InputError, match="unexpected end of file"):
        bvh.read_bvh(path)
    path = tmp_path / "binary.bvh"
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(InputError, match="not a text BVH"):
        bvh.read_bvh(path)


def test_missing_file_is_a_missing_asset(tmp_path):
    with pytest.raises(MissingAssetError, match="BVH file not found"):
        bvh.read_bvh(tmp_path / "nope.bvh")
    with pytest.raises(InputError, match="no joint named 'Head'"):
        bvh.read_bvh(write_tiny(tmp_path, ["0 0 0 0 0 0 0 0 0"])).index("Head")


def test_partial_forward_kinematics_matches_the_full_one():
    clip = bvh.read_bvh(shared_path("data", "cmu", "007", "007_02.bvh"))
    hand = clip.index("CC_Base_L_Hand")
    chain = bvh.ancestors(clip, [hand])
    assert chain[0] == 0 and chain[-1] == hand and len(chain) < len(clip.names) // 3
    full_rot, full_pos = bvh.forward_kinematics(clip)
    rot, pos = bvh.forward_kinematics(clip, [hand])
    assert np.allclose(pos[:, chain], full_pos[:, chain]) and np.allclose(rot[:, chain], full_rot[:, chain])
