"""Batched, pure-JAX TacTip rendering: MJX state -> per-sensor tactile images, no OpenGL.

Modules: config (TactileConfig), camera (pinhole rays, undeformed skin), raycast (closed-form ray /
primitive tests), images (indentation and Tactile Gym depth image), markers (TacTip pins), randomise
(sim-to-real augmentation), renderer (TactileRenderer, the glue from mjx.Data).
Image axes: looking out of the skin along the sensor's +x, row 0 is up (+z, rows grow towards −z) and
column 0 is +y (columns grow towards −y).
"""
from bitouch_mjx.tactile.config import TactileConfig
from bitouch_mjx.tactile.renderer import TactileRenderer

__all__ = ["TactileConfig", "TactileRenderer"]
