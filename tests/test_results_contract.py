"""The results contract round-trips and refuses malformed files, naming the offending key."""
from __future__ import annotations

import json

import numpy as np
import pytest

from wham_blender.io import results as R
from wham_blender.errors import InputError, MissingAssetError


def _results(T=12, F=7, start=2) -> R.Results:
    rng = np.random.default_rng(0)
    from scipy.spatial.transform import Rotation

    rot = Rotation.random(F * 24, random_state=1).as_matrix().reshape(F, 24, 3, 3)
    person = R.PersonResult(
        track_id=3, frame_ids=np.arange(start, start + F), pose_cam=rot, pose_world=rot[:, ::-1].copy(),
        betas=rng.normal(size=(F, 10)), trans_cam=rng.normal(size=(F, 3)), trans_world=rng.normal(size=(F, 3)),
        contact=rng.uniform(size=(F, 4)), model="baseline", weights_sha256="abc",
        keypoints_2d=rng.uniform(size=(F, 17, 3)))
    return R.Results(fps=29.97, n_frames=T, width=640, height=360, intrinsics=np.eye(3),
                     cam_R=np.tile(np.eye(3), (T, 1, 1)), cam_angvel=np.zeros((T, 6)), camera_source="footage",
                     persons={3: person}, timestamps=np.arange(T) / 29.97, video_path="clip.mp4")


def test_round_trip_keeps_values_dtypes_and_metadata(tmp_path):
    original = _results()
    path = original.save(tmp_path / "r.npz")
    loaded = R.load(path)
    assert loaded.fps == pytest.approx(29.97) and loaded.n_frames == 12 and loaded.camera_source == "footage"
    p, q = original.persons[3], loaded.persons[3]
    assert q.model == "baseline" and q.weights_sha256 == "abc"
    assert q.pose_cam.dtype == np.float32 and q.frame_ids.dtype == np.int64
    np.testing.assert_allclose(q.pose_world, p.pose_world, atol=1e-6)
    np.testing.assert_array_equal(q.frame_ids, p.frame_ids)
    assert q.bbox is None and q.keypoints_2d.shape == (7, 17, 3)
    assert loaded.timestamps.dtype == np.float64
    assert "numpy" in loaded.software


def test_file_loads_without_pickle(tmp_path):
    path = _results().save(tmp_path / "r.npz")
    with np.load(path, allow_pickle=False) as data:
        meta = json.loads(str(data["meta"]))
    assert meta["schema"] == R.SCHEMA and meta["schema_version"] == R.SCHEMA_VERSION


@pytest.mark.parametrize("mutate, key", [
    (lambda r: setattr(r.persons[3], "pose_cam", r.persons[3].pose_cam[:, :23]), "person.3.pose_cam"),
    (lambda r: setattr(r.persons[3], "contact", r.persons[3].contact[:-1]), "person.3.contact"),
    (lambda r: setattr(r, "cam_R", r.cam_R[:-1]), "video.cam_R"),
    (lambda r: setattr(r.persons[3], "frame_ids", r.persons[3].frame_ids[::-1].copy()), "person.3.frame_ids"),
    (lambda r: setattr(r.persons[3], "frame_ids", r.persons[3].frame_ids.astype(np.float32)), "person.3.frame_ids"),
    (lambda r: setattr(r.persons[3], "betas", np.full((7, 10), np.nan)), "person.3.betas"),
    (lambda r: setattr(r, "camera_source", "telepathy"), "meta.camera_source"),
])
def test_invalid_results_name_the_key_and_leave_existing_file(tmp_path, mutate, key):
    path = _results().save(tmp_path / "r.npz")
    before = path.read_bytes()
    bad = _results()
    mutate(bad)
    with pytest.raises(InputError, match=key.replace(".", r"\.")):
        bad.save(path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["r.npz"]  # no temporary file left behind


def test_load_rejects_foreign_and_damaged_files(tmp_path):
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(InputError, match="'meta' is missing"):
        R.load(tmp_path / "other.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="not a results file"):
        R.load(tmp_path / "junk.npz")
    with pytest.raises(MissingAssetError, match="not found"):
        R.load(tmp_path / "missing.npz")
    # A file whose arrays were edited by hand is caught on load, naming the key.
    path = _results().save(tmp_path / "r.npz")
    with np.load(path) as data:
        arrays = dict(data)
    arrays["person.3.trans_world"] = arrays["person.3.trans_world"][:, :2]
    np.savez(tmp_path / "edited.npz", **arrays)
    with pytest.raises(InputError, match=r"person\.3\.trans_world"):
        R.load(tmp_path / "edited.npz")


def test_newer_schema_is_refused(tmp_path):
    path = _results().save(tmp_path / "r.npz")
    with np.load(path) as data:
        arrays = dict(data)
    meta = json.loads(str(arrays["meta"]))
    meta["schema_version"] = R.SCHEMA_VERSION + 1
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(tmp_path / "future.npz", **arrays)
    with pytest.raises(InputError, match="schema_version"):
        R.load(tmp_path / "future.npz")
