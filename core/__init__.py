"""Small helpers below both `mjx_tactile` and `models` (and `train`): numerics, pytrees,
dotted config keys, atomic file writes, MuJoCo's GL backend and a quiet mujoco.mjx import.
It imports none of the project's packages."""
