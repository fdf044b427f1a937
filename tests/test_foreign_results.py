"""Import of the official WHAM demo's wham_output.pkl and GVHMR's hmr4d_results.pt.

The files are written by the tests in those tools' layouts (joblib.dump of a defaultdict of
dicts; torch.save of dicts of tensors) from a synthetic walk whose contract values are known.
"""
from __future__ import annotations

import collections
import os
import pickle

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import conftest
from test_bake_data import walk_results, write_clip
from wham_blender.solvers import foreign_results
from wham_blender.body import skeleton
from wham_blender.errors import InputError


def _axis_angle(pose):
    n = len(pose)
    return Rotation.from_matrix(pose.reshape(-1, 3, 3).astype(np.float64)).as_rotvec().reshape(n, 72)


def wham_layout(res):
    """The demo's per-track dict (wham-network.md §5.3) for a synthetic Results (no SMPL model)."""
    rest = skeleton.default_rest_joints()
    hip_offset = (rest[1] + rest[2]) / 2 - rest[0]
    out = collections.defaultdict(dict)
    for tid, p in res.persons.items():
        hips = p.trans_world + np.einsum("fij,j->fi", p.pose_world[:, 0].astype(np.float64), hip_offset)
        out[tid]["pose"] = _axis_angle(p.pose_cam).astype(np.float32)
        out[tid]["trans"] = p.trans_cam.astype(np.float32)          # J0 = 0 for the default skeleton
        out[tid]["pose_world"] = _axis_angle(p.pose_world).astype(np.float32)
        out[tid]["trans_world"] = hips.astype(np.float32)
        out[tid]["betas"] = p.betas
        out[tid]["verts"] = np.zeros((p.n_frames, 8, 3), np.float32)
        out[tid]["frame_ids"] = p.frame_ids
    return out


@pytest.fixture(scope="module")
def joblib():
    return pytest.importorskip("joblib", reason="joblib writes the reference layout (pip install joblib)")


@pytest.mark.parametrize("compress", [0, 3])
def test_wham_output_pkl_converts_to_the_contract(tmp_path, joblib, compress):
    truth = walk_results(two_people=True)
    path = tmp_path / "wham_output.pkl"
    joblib.dump(wham_layout(truth), path, compress=compress)
    res = foreign_results.load_wham_output(path, width=truth.width, height=truth.height, fps=truth.fps)
    assert sorted(res.persons) == [1, 2] and res.camera_source == "imported"
    for tid, p in res.persons.items():
        t = truth.persons[tid]
        np.testing.assert_array_equal(p.frame_ids, t.frame_ids)
        np.testing.assert_allclose(p.pose_world, t.pose_world, atol=1e-5)
        np.testing.assert_allclose(p.trans_world, t.trans_world, atol=1e-5)   # hip centre → pelvis
        np.testing.assert_allclose(p.trans_cam, t.trans_cam, atol=1e-5)
        assert 0 < p.contact.mean() < 1
    np.testing.assert_allclose(res.cam_R, truth.cam_R, atol=1e-5)
    np.testing.assert_allclose(res.cam_position, truth.cam_position, atol=1e-4)
    assert res.intrinsics[0, 0] == pytest.approx(np.hypot(truth.width, truth.height))


def test_wham_output_with_smpl_model_uses_its_pelvis(tmp_path, joblib):
    from wham_blender.body import smpl as body_model

    smpl = body_model.load_smpl(conftest.shared_path("golden", "smpl_synthetic.npz"))
    truth = walk_results(gap=None)
    layout = wham_layout(truth)
    J0 = smpl.J_regressor[0].astype(np.float64) @ smpl.v_template.astype(np.float64)
    layout[1]["trans"] = (truth.persons[1].trans_cam - J0).astype(np.float32)
    path = tmp_path / "wham_output.pkl"
    joblib.dump(layout, path)
    res = foreign_results.load_wham_output(path, width=320, height=240, smpl=smpl)
    np.testing.assert_allclose(res.persons[1].trans_cam, truth.persons[1].trans_cam, atol=1e-5)
    assert res.persons[1].rest_joints is not None and np.allclose(res.persons[1].rest_joints[0], 0)


def test_wham_output_reads_frame_facts_from_the_clip(tmp_path, joblib):
    truth = walk_results(fps=25.0)
    clip = write_clip(tmp_path / "walk.mp4", truth)
    joblib.dump(wham_layout(truth), tmp_path / "wham_output.pkl")
    res = foreign_results.load_foreign(tmp_path / "wham_output.pkl", video_path=str(clip))
    assert (res.width, res.height, res.n_frames, res.fps) == (320, 240, 48, pytest.approx(25.0))
    assert res.video_path == str(clip)
    with pytest.raises(InputError, match="give the clip"):
        foreign_results.load_foreign(tmp_path / "wham_output.pkl")


class _Exploit:
    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_pickles_that_reference_code_are_refused_unrun(tmp_path):
    exploit = _Exploit()
    exploit.marker = tmp_path / "pwned"
    path = tmp_path / "wham_output.pkl"
    path.write_bytes(pickle.dumps({0: {"pose": exploit}}))
    with pytest.raises(foreign_results.UnsafeFileError, match="system"):
        foreign_results.safe_load_pickle(path)
    assert not exploit.marker.exists()
    path.write_bytes(pickle.dumps({0: np.array([object()], dtype=object)}))
    with pytest.raises(foreign_results.UnsafeFileError):
        foreign_results.safe_load_pickle(path)


def test_malformed_wham_file_names_the_missing_key(tmp_path, joblib):
    layout = wham_layout(walk_results())
    del layout[1]["trans_world"]
    joblib.dump(layout, tmp_path / "wham_output.pkl")
    with pytest.raises(InputError, match="trans_world"):
        foreign_results.load_wham_output(tmp_path / "wham_output.pkl", width=320, height=240)
    (tmp_path / "junk.pkl").write_bytes(b"not a pickle")
    with pytest.raises(InputError):
        foreign_results.load_wham_output(tmp_path / "junk.pkl", width=320, height=240)


def gvhmr_layout(res):
    import torch

    p = res.persons[1]
    n = p.n_frames

    def params(pose, pelvis):
        aa = _axis_angle(pose).reshape(n, 24, 3)
        return {"global_orient": torch.tensor(aa[:, 0], dtype=torch.float32),
                "body_pose": torch.tensor(aa[:, 1:22].reshape(n, 63), dtype=torch.float32),
                "betas": torch.zeros(n, 10), "transl": torch.tensor(pelvis, dtype=torch.float32)}

    K = torch.tensor(res.intrinsics, dtype=torch.float32)
    K[0, 2], K[1, 2] = res.width / 2, res.height / 2
    return {"smpl_params_global": params(p.pose_world, p.trans_world),
            "smpl_params_incam": params(p.pose_cam, p.trans_cam),
            "K_fullimg": K.repeat(n, 1, 1), "net_outputs": {"static_conf_logits": torch.zeros(n, 6)}}


def test_gvhmr_results_convert_to_the_contract(tmp_path):
    torch = pytest.importorskip("torch")
    truth = walk_results(gap=None)
    for k in (22, 23):   # GVHMR carries no SMPL hand joints
        truth.persons[1].pose_world[:, k] = np.eye(3)
        truth.persons[1].pose_cam[:, k] = np.eye(3)
    torch.save(gvhmr_layout(truth), tmp_path / "hmr4d_results.pt")
    res = foreign_results.load_foreign(tmp_path / "hmr4d_results.pt")
    p, t = res.persons[0], truth.persons[1]
    assert (res.width, res.height, res.fps, res.n_frames) == (320, 240, 30.0, 48)
    np.testing.assert_allclose(p.pose_world, t.pose_world, atol=1e-5)
    np.testing.assert_allclose(p.trans_world, t.trans_world, atol=1e-5)
    np.testing.assert_allclose(res.cam_R, truth.cam_R, atol=1e-5)
    np.testing.assert_allclose(res.cam_position, truth.cam_position, atol=1e-4)


def test_gvhmr_file_with_objects_is_refused(tmp_path):
    torch = pytest.importorskip("torch")
    exploit = _Exploit()
    exploit.marker = tmp_path / "pwned"
    torch.save({"smpl_params_global": exploit}, tmp_path / "hmr4d_results.pt")
    with pytest.raises(foreign_results.UnsafeFileError):
        foreign_results.load_foreign(tmp_path / "hmr4d_results.pt")
    assert not exploit.marker.exists()
    torch.save({"K_fullimg": torch.eye(3)}, tmp_path / "other.pt")
    with pytest.raises(InputError, match="smpl_params_global"):
        foreign_results.load_foreign(tmp_path / "other.pt")


@pytest.mark.parametrize("compress", ["gzip", "bz2", "xz", "lzma"])
def test_every_joblib_compressor_reads_back(tmp_path, joblib, compress):
    data = {0: {"a": np.arange(12, dtype=np.float32).reshape(3, 4), "b": np.asfortranarray(np.eye(3))}}
    joblib.dump(data, tmp_path / "x.pkl", compress=(compress, 3))
    back = foreign_results.safe_load_pickle(tmp_path / "x.pkl")
    np.testing.assert_array_equal(back[0]["a"], data[0]["a"])
    np.testing.assert_array_equal(back[0]["b"], data[0]["b"])
    (tmp_path / "p1.pkl").write_bytes(pickle.dumps([np.ones(2)], protocol=1))   # starts with ']'
    np.testing.assert_array_equal(foreign_results.safe_load_pickle(tmp_path / "p1.pkl")[0], np.ones(2))
