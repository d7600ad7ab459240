"""Robot model: one description, URDF (Pinocchio) and MJCF (MuJoCo) generated from it."""
