"""The optional YOLO detector explains what is missing instead of downloading anything."""
from __future__ import annotations

import pytest

from wham_blender.errors import MissingAssetError
from wham_blender.people.yolo_detector import YoloPersonDetector, YoloSettings, yolo_available


def test_missing_weights_name_the_file(tmp_path):
    with pytest.raises(MissingAssetError, match="yolov8x.pt"):
        YoloPersonDetector(YoloSettings(weights=str(tmp_path / "yolov8x.pt")))


@pytest.mark.skipif(yolo_available(), reason="licensed weights: ultralytics (AGPL) is installed here; this checks the message given without it")
def test_missing_package_gives_the_fix(tmp_path):
    weights = tmp_path / "yolov8x.pt"
    weights.write_bytes(b"user weights")
    with pytest.raises(MissingAssetError, match="pip install ultralytics"):
        YoloPersonDetector(YoloSettings(weights=str(weights)))
