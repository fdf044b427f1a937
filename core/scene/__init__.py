"""Scene data of a capture: collection and records, armature, bone keys, markers, camera,
fingers, foot lock, the review strip and the preview render (imports only the engine)."""
