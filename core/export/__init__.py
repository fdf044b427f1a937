"""FBX (presets) and glTF-binary export of a capture or a retargeted rig."""
