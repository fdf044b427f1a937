"""Stage 1, people: detection, tracking, 2D keypoints (MediaPipe by default, ViTPose-H when given) and the
official image front end (ViT backbone, HMR2.0 features)."""
