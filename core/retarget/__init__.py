"""Retargeting onto any armature: bone maps (``retarget_maps/*.json``), the solve, the rig loader."""
