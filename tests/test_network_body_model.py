"""SMPL loaders (restricted unpickler, npz, regressors) and the batched LBS forward."""
from __future__ import annotations

import os
import pickle
import sys
import types

import numpy as np
import pytest
import scipy.sparse
import torch

from conftest import shared_path
from wham_blender.body.lbs import BodyModel
from wham_blender.body.smpl import SMPLData, find_smpl_model, load_regressors, load_smpl, rest_joints
from wham_blender.errors import InputError, MissingAssetError, UnsafeFileError
from wham_blender.body.rotations_torch import axis_angle_to_matrix


@pytest.fixture(scope="module")
def smpl_npz():
    return load_smpl(shared_path("golden", "smpl_synthetic.npz"))


@pytest.fixture(scope="module")
def raw_npz():
    with np.load(shared_path("golden", "smpl_synthetic.npz")) as npz:
        return {k: npz[k] for k in npz.files}


TINY_V = 60


def _tiny_model_dict(raw):
    """A 60-vertex model in the official pickle layout (sparse J_regressor) for test pickles."""
    part = {k: raw[k][:TINY_V] for k in ("v_template", "shapedirs", "posedirs", "weights")}
    return part | {"kintree_table": raw["kintree_table"], "f": np.array([[0, 1, 2], [3, 4, 5]], np.uint32),
                   "J_regressor": scipy.sparse.csc_matrix(raw["J_regressor"][:, :TINY_V])}


def test_pkl_and_npz_give_the_same_model(smpl_npz):
    from_pkl = load_smpl(shared_path("golden", "smpl_synthetic.pkl"))
    for name in ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "faces", "parents"):
        np.testing.assert_array_equal(getattr(from_pkl, name), getattr(smpl_npz, name), err_msg=name)
    assert from_pkl.posedirs.shape == (207, 6890 * 3)
    assert from_pkl.parents[0] == -1 and from_pkl.faces.dtype == np.int64
    assert set(smpl_npz.regressors) >= {"J_regressor_wham", "J_regressor_feet"}


class _Exploit:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.mark.parametrize("protocol", [2, 4])
def test_pickle_with_os_system_is_refused_and_never_runs(tmp_path, raw_npz, protocol):
    marker = tmp_path / "pwned"
    model = _tiny_model_dict(raw_npz) | {"bs_style": _Exploit(marker)}
    path = tmp_path / "SMPL_NEUTRAL.pkl"
    path.write_bytes(pickle.dumps(model, protocol=protocol))
    with pytest.raises(UnsafeFileError, match=r"(posix|os)\.system"):
        load_smpl(path)
    assert not marker.exists()


@pytest.mark.parametrize("target", ["builtins.eval", "subprocess.Popen", "numpy.load", "torch.load"])
def test_pickle_with_other_callables_is_refused(tmp_path, target):
    module, name = target.rsplit(".", 1)
    # GLOBAL 'module name', then call it with one string argument (REDUCE).
    payload = b"\x80\x02c" + module.encode() + b"\n" + name.encode() + b"\nX\x01\x00\x00\x001\x85R."
    path = tmp_path / "evil.pkl"
    path.write_bytes(payload)
    with pytest.raises(UnsafeFileError, match=name):
        load_smpl(path)


@pytest.mark.parametrize("protocol", [0, 2])  # 0: copy_reg._reconstructor path, 2: NEWOBJ path
def test_chumpy_objects_are_read_as_their_stored_values(tmp_path, raw_npz, monkeypatch, protocol):
    """Official SMPL pickles hold chumpy ``Ch`` objects; their state's ``x`` array is used, no chumpy code runs."""
    chumpy = types.ModuleType("chumpy")
    ch = types.ModuleType("chumpy.ch")

    class Ch:  # what a chumpy array pickles as: the class plus a state dict holding 'x'
        def __init__(self, x):
            self.x = x
            self._dirty_vars = set()

    Ch.__module__, Ch.__qualname__ = "chumpy.ch", "Ch"
    ch.Ch = Ch
    monkeypatch.setitem(sys.modules, "chumpy", chumpy)
    monkeypatch.setitem(sys.modules, "chumpy.ch", ch)
    model = _tiny_model_dict(raw_npz)
    model["shapedirs"] = Ch(raw_npz["shapedirs"][:TINY_V].astype(np.float64))
    model["v_template"] = Ch(raw_npz["v_template"][:TINY_V].astype(np.float64))
    path = tmp_path / "SMPL_NEUTRAL.pkl"
    path.write_bytes(pickle.dumps(model, protocol=protocol))
    monkeypatch.delitem(sys.modules, "chumpy.ch")
    monkeypatch.delitem(sys.modules, "chumpy")
    data = load_smpl(path)
    np.testing.assert_array_equal(data.shapedirs, raw_npz["shapedirs"][:TINY_V])
    np.testing.assert_array_equal(data.v_template, raw_npz["v_template"][:TINY_V])
    np.testing.assert_array_equal(data.J_regressor, raw_npz["J_regressor"][:, :TINY_V])
    assert data.posedirs.shape == (207, TINY_V * 3)
    assert "chumpy" not in sys.modules


def test_truncated_or_wrong_model_files_give_clear_errors(tmp_path, raw_npz):
    good = shared_path("golden", "smpl_synthetic.pkl").read_bytes()
    truncated = tmp_path / "SMPL_NEUTRAL.pkl"
    truncated.write_bytes(good[: len(good) // 3])
    with pytest.raises(InputError, match="not a readable SMPL pickle"):
        load_smpl(truncated)
    partial = tmp_path / "partial.npz"
    np.savez(partial, **{k: v for k, v in raw_npz.items() if k != "weights"})
    with pytest.raises(InputError, match="'weights' is missing"):
        load_smpl(partial)
    bad_shape = tmp_path / "bad.npz"
    np.savez(bad_shape, **(raw_npz | {"posedirs": raw_npz["posedirs"][:, :, :100]}))
    with pytest.raises(InputError, match="posedirs"):
        load_smpl(bad_shape)
    pickled_npz = tmp_path / "objects.npz"
    np.savez(pickled_npz, **(raw_npz | {"f": np.array([{"a": 1}], dtype=object)}))
    with pytest.raises(InputError, match="pickled objects"):
        load_smpl(pickled_npz)
    with pytest.raises(MissingAssetError):
        load_smpl(tmp_path / "absent.pkl")


def test_find_smpl_model_and_regressors(tmp_path, raw_npz):
    with pytest.raises(MissingAssetError, match="SMPL_NEUTRAL.pkl.*basicModel_neutral_lbs_10_207_0_v1.0.0.pkl"):
        find_smpl_model(tmp_path)
    (tmp_path / "basicModel_neutral_lbs_10_207_0_v1.0.0.pkl").write_bytes(b"")
    assert find_smpl_model(tmp_path).name == "basicModel_neutral_lbs_10_207_0_v1.0.0.pkl"
    with pytest.raises(MissingAssetError, match="J_regressor_wham.npy, J_regressor_feet.npy"):
        load_regressors(tmp_path)
    np.save(tmp_path / "J_regressor_wham.npy", raw_npz["J_regressor_wham"])
    with pytest.raises(MissingAssetError, match="J_regressor_feet.npy"):
        load_regressors(tmp_path)
    np.save(tmp_path / "J_regressor_feet.npy", raw_npz["J_regressor_feet"][:3])
    with pytest.raises(InputError, match="3 rows, expected 4"):
        load_regressors(tmp_path)
    np.save(tmp_path / "J_regressor_feet.npy", np.array([{"x": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(InputError, match="plain numeric"):
        load_regressors(tmp_path)
    np.save(tmp_path / "J_regressor_feet.npy", raw_npz["J_regressor_feet"])
    np.save(tmp_path / "J_regressor_h36m.npy", raw_npz["J_regressor_h36m"])
    regs = load_regressors(tmp_path, n_vertices=6890)
    assert set(regs) == {"J_regressor_wham", "J_regressor_feet", "J_regressor_h36m"}
    assert regs["J_regressor_wham"].shape == (31, 6890) and regs["J_regressor_wham"].dtype == np.float32


def _numpy_lbs(data: SMPLData, rotmats: np.ndarray, betas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Plain float64 LBS, one frame, written from the SMPL paper's equations."""
    v_shaped = data.v_template + data.shapedirs[:, :, :10] @ betas
    joints = data.J_regressor @ v_shaped
    pose_feature = (rotmats[1:] - np.eye(3)).reshape(-1)
    v_posed = v_shaped + (pose_feature @ data.posedirs).reshape(-1, 3)
    world = [None] * 24
    for j in range(24):
        local = np.eye(4)
        local[:3, :3] = rotmats[j]
        local[:3, 3] = joints[j] - (joints[data.parents[j]] if j else 0.0)
        world[j] = local if j == 0 else world[data.parents[j]] @ local
    skin = []
    for j in range(24):
        g = world[j].copy()
        g[:3, 3] -= g[:3, :3] @ joints[j]
        skin.append(g)
    blended = np.einsum("vj,jab->vab", data.weights.astype(np.float64), np.stack(skin))
    verts = np.einsum("vab,vb->va", blended[:, :3, :3], v_posed) + blended[:, :3, 3]
    return verts, np.stack([w[:3, 3] for w in world])


def test_lbs_forward_matches_reference_and_hip_centring(smpl_npz):
    rng = np.random.default_rng(5)
    rotvecs = rng.normal(scale=0.4, size=(3, 24, 3))
    betas = rng.normal(size=(3, 10))
    model = BodyModel(smpl_npz, chunk=2).double()
    rotmats = axis_angle_to_matrix(torch.tensor(rotvecs))
    out = model(rotmats, torch.tensor(betas))
    data64 = SMPLData(**{k: (v.astype(np.float64) if isinstance(v, np.ndarray) and v.dtype == np.float32 else v)
                         for k, v in vars(smpl_npz).items()})
    for i in range(3):
        verts, joints = _numpy_lbs(data64, rotmats[i].numpy(), betas[i])
        np.testing.assert_allclose(out["vertices"][i].numpy(), verts, atol=1e-7)
        np.testing.assert_allclose(out["joints"][i].numpy(), joints, atol=1e-7)
        np.testing.assert_allclose(out["wham_joints"][i].numpy(), smpl_npz.regressors["J_regressor_wham"] @ verts, atol=1e-6)
    centred = model(rotmats, torch.tensor(betas), hip_centre=True)
    offset = out["wham_joints"][:, [11, 12]].mean(1)
    torch.testing.assert_close(centred["offset"], offset)
    torch.testing.assert_close(centred["feet"], out["feet"] - offset[:, None])
    torch.testing.assert_close(centred["vertices"], out["vertices"] - offset[:, None])
    sparse = model(rotmats, torch.tensor(betas), hip_centre=True, return_vertices=False)
    assert "vertices" not in sparse
    for key in ("joints", "wham_joints", "feet", "offset"):
        torch.testing.assert_close(sparse[key], centred[key], atol=1e-9, rtol=0)


def test_identity_pose_gives_template_and_rest_joints(smpl_npz):
    model = BodyModel(smpl_npz)
    out = model(torch.eye(3).expand(1, 24, 3, 3), torch.zeros(1, 10))
    np.testing.assert_allclose(out["vertices"][0].numpy(), smpl_npz.v_template, atol=1e-6)
    rest = rest_joints(smpl_npz)
    np.testing.assert_allclose(rest, out["joints"][0].numpy() - out["joints"][0, 0].numpy(), atol=1e-6)
    assert rest.shape == (24, 3) and np.all(rest[0] == 0)
    assert model.state_dict() == {}  # SMPL buffers never enter a checkpoint


def test_bad_forward_inputs_raise(smpl_npz):
    model = BodyModel(smpl_npz)
    from wham_blender.errors import InputError
    with pytest.raises(InputError, match=r"\(N, 24, 3, 3\)"):
        model(torch.zeros(2, 23, 3, 3), torch.zeros(2, 10))
    with pytest.raises(InputError, match="11 components"):
        model(torch.eye(3).expand(2, 24, 3, 3), torch.zeros(2, 11))
