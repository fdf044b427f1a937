"""Stage 2, camera: the CameraMotion type, rotation from the footage (KLT + Kabsch), pycolmap, gyro logs,
and intrinsics (focal length)."""
