"""`python -m train.byol --config=configs/byol_audio.py`: BYOL-A on the contact-microphone
log-mel spectrograms (record them with `python -m mjx_tactile.demos --set audio=true`)."""

from configs import byol_tactile


def get_config():
  config = byol_tactile.get_config()
  config.modality = "audio"          # spectrograms from /observations/audio
  config.workdir = "runs/byol_audio"
  return config
