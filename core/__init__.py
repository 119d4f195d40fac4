"""Small helpers below both `mjx_tactile` and `models` (and `train`): numerics, pytrees,
dotted config keys and atomic file writes. It imports none of the project's packages."""
