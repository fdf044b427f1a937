"""The body: rotations (numpy and torch, quaternions w-first everywhere), the 24-joint skeleton and its
kinematics, SMPL data (safe loader, no torch) and linear blend skinning (torch)."""
