"""Engine work from Blender: the job runner (thread / subprocess, progress, cancel), batch capture,
the sidebar's properties and preferences as frozen settings."""
