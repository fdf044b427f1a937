"""Files in and out: video decoding, the results contract, gyro logs, BVH, checkpoints, atomic writes,
and importers of results made by other tools. Depends only on ``errors`` and ``body``."""
