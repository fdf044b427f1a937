"""A results file baked into a capture (armatures, body meshes, camera, markers), and the
file-to-files paths of the CLI and ``headless`` (bake, retarget)."""
