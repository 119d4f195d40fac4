"""Task code: joins `mjx_tactile` envs with `models` (priors, encoders, rewards), passing
the models into the envs as functions. Jobs in `train/` sit on top."""

from core.mjx_import import import_mjx_quietly

import_mjx_quietly()
