"""Blender-side work: the only package that touches bpy.data.

core turns results files (the engine's ``io/results.py`` contract) into scenes and exports them.
One subpackage per job, importing one way (``tests/test_architecture.py`` checks it):
``scene`` (scene data: armature, keys, markers, camera, foot lock, review, preview) →
``export`` (FBX / glTF) → ``retarget`` (onto the user's rig) → ``capture`` (a results file baked
into a capture, the CLI's file-to-files paths) → ``jobs`` (the engine job runner, batch, the
sidebar's settings). It imports the engine with relative imports and never imports
``operators``, ``panels``, ``preferences`` or ``properties``.
"""
