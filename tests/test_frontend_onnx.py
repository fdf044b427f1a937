"""The ONNX detector plug-in point, with tiny ONNX models built by the test itself."""
from __future__ import annotations

import json

import numpy as np
import pytest

from test_frontend_clips import CROSSING_CLIP

onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402

from wham_blender.people.detection import DetectionSettings  # noqa: E402
from wham_blender.errors import InputError, MissingAssetError  # noqa: E402
from wham_blender.people.onnx_detector import OnnxPersonDetector, letterbox  # noqa: E402
from wham_blender.people.tracking import TrackingSettings, track_people  # noqa: E402


def constant_detector(path, table: np.ndarray, size=(320, 320), dynamic=False):
    """An ONNX graph that returns ``table`` (plus 0 × the image mean, so the image is an input
    the graph really reads)."""
    shape = ["batch", 3, "h", "w"] if dynamic else [1, 3, *size]
    image = helper.make_tensor_value_info("images", TensorProto.FLOAT, shape)
    out = helper.make_tensor_value_info("output", TensorProto.FLOAT, list(table.shape))
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["mean"], keepdims=0),
        helper.make_node("Mul", ["mean", "zero"], ["nothing"]),
        helper.make_node("Add", ["table", "nothing"], ["output"]),
    ]
    inits = [numpy_helper.from_array(table.astype(np.float32), "table"),
             numpy_helper.from_array(np.zeros((), np.float32), "zero")]
    graph = helper.make_graph(nodes, "tiny_detector", [image], [out], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def _to_input(box_xyxy, scale, offset):
    """Frame box → letterboxed input box (the contract's forward mapping)."""
    box = np.asarray(box_xyxy, np.float64)
    return box * scale + np.tile(offset, 2)


def test_letterbox_keeps_aspect_and_centres():
    frame = np.full((360, 640, 3), 200, np.uint8)
    tensor, scale, offset = letterbox(frame, (320, 320))
    assert tensor.shape == (1, 3, 320, 320) and tensor.dtype == np.float32
    assert scale == pytest.approx(0.5)
    np.testing.assert_allclose(offset, [0, 70])
    assert tensor[0, :, 0, 0] == pytest.approx(114 / 255)  # padding
    assert tensor[0, :, 160, 160] == pytest.approx(200 / 255)  # picture


def test_yolo_layout_is_decoded_filtered_and_mapped_back(tmp_path):
    frame = np.zeros((360, 640, 3), np.uint8)
    _, scale, offset = letterbox(frame, (320, 320))
    person = _to_input([100, 40, 220, 330], scale, offset)
    # (1, 4 + 2 classes, 4 anchors): person, a near-duplicate, a weak person, a confident cat
    columns = []
    for box, person_score, cat_score in [(person, 0.9, 0.0), (person + 2, 0.8, 0.0),
                                         (person + 60, 0.3, 0.0), (person - 40, 0.0, 0.95)]:
        x0, y0, x1, y1 = box
        columns.append([(x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0, person_score, cat_score])
    columns += [[0.0] * 6] * 6  # empty anchors: real exports have thousands (the longer axis)
    table = np.asarray(columns, np.float32).T[None]  # (1, 6, 10)
    detector = OnnxPersonDetector(constant_detector(tmp_path / "yolo.onnx", table))
    boxes, scores = detector.detect(frame)
    assert boxes.shape == (1, 4)
    np.testing.assert_allclose(boxes[0], [100, 40, 220, 330], atol=1e-3)
    assert scores[0] == pytest.approx(0.9)
    assert detector.cache_key.startswith("onnx:")


def test_transposed_yolo_and_box_table_layouts(tmp_path):
    frame = np.zeros((480, 480, 3), np.uint8)  # square: scale 2/3, no padding
    _, scale, offset = letterbox(frame, (320, 320))
    box = _to_input([60, 30, 180, 400], scale, offset)
    x0, y0, x1, y1 = box
    yolo_t = np.array([[[(x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0, 0.7]] * 1], np.float32)
    yolo_t = np.concatenate([yolo_t, np.zeros((1, 9, 5), np.float32)], axis=1)  # (1, 10, 5)
    found, _ = OnnxPersonDetector(constant_detector(tmp_path / "t.onnx", yolo_t),
                                  output_format="yolo").detect(frame)
    np.testing.assert_allclose(found, [[60, 30, 180, 400]], atol=1e-3)
    rows = np.array([[*box, 0.8, 0], [*(box + 100), 0.9, 2]], np.float32)  # person, class 2
    found, scores = OnnxPersonDetector(constant_detector(tmp_path / "b.onnx", rows)).detect(frame)
    np.testing.assert_allclose(found, [[60, 30, 180, 400]], atol=1e-3)
    assert scores.tolist() == pytest.approx([0.8])


def test_dynamic_input_uses_the_given_size(tmp_path):
    rows = np.array([[10, 10, 100, 200, 0.9]], np.float32)
    detector = OnnxPersonDetector(constant_detector(tmp_path / "d.onnx", rows, dynamic=True),
                                  input_size=(256, 256))
    assert detector.input_size == (256, 256)
    boxes, _ = detector.detect(np.zeros((256, 256, 3), np.uint8))
    np.testing.assert_allclose(boxes, [[10, 10, 100, 200]], atol=1e-3)


def test_missing_and_broken_models_give_named_errors(tmp_path):
    with pytest.raises(MissingAssetError, match="not found") as err:
        OnnxPersonDetector(tmp_path / "yolov8x.onnx")
    assert isinstance(err.value, MissingAssetError)
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"\x00" * 64)
    with pytest.raises(InputError, match="cannot load"):
        OnnxPersonDetector(junk)
    with pytest.raises(InputError, match="output_format"):
        OnnxPersonDetector(constant_detector(tmp_path / "ok.onnx", np.zeros((1, 5), np.float32)),
                           output_format="ssd")


def test_wrong_output_shape_is_refused(tmp_path):
    model = constant_detector(tmp_path / "bad.onnx", np.zeros((1, 2, 3, 4), np.float32))
    with pytest.raises(InputError, match="output"):
        OnnxPersonDetector(model).detect(np.zeros((320, 320, 3), np.uint8))


def test_plugged_in_detector_is_the_search_when_the_built_in_one_is_off(tmp_path):
    """On the rendered two-person clip, with BlazePose's own whole-frame and tile search and
    HOG switched off, nobody is found; the plug-in's two boxes (here: the people's true
    first-frame boxes, returned by a constant graph) start both tracks, which BlazePose then
    follows."""
    if not CROSSING_CLIP.exists():
        pytest.skip("rendered clip not in the repo")
    truth = json.loads(CROSSING_CLIP.with_suffix(".json").read_text())
    frame = np.zeros((truth["height"], truth["width"], 3), np.uint8)
    _, scale, offset = letterbox(frame, (320, 320))
    rows = np.array([[*_to_input(truth["persons"][p]["boxes"][0], scale, offset), 0.9]
                     for p in ("0", "1")], np.float32)
    detector = OnnxPersonDetector(constant_detector(tmp_path / "two.onnx", rows))
    off = DetectionSettings(whole_frame_search=False, tile_search=False, hog_proposals=False,
                            search_interval=1000)
    settings = TrackingSettings(stop=20, min_track_frames=15, detection=off)
    assert track_people(CROSSING_CLIP, settings).tracks == {}
    found = track_people(CROSSING_CLIP, settings, detector=detector)
    assert len(found.tracks) == 2
    starts = sorted(float(t.keypoints[0, 0, 0]) for t in found.tracks.values())
    assert starts[0] < 320 < starts[1]  # one person on each side of the frame
