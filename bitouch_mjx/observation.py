"""The keys of a task's observation dict, one name each from the env to the networks, the exported policy
(numpy and ONNX), the robot loop and the Gymnasium spaces.

The images' key starts with 'pixels/' because brax's PPO keeps running normalisation statistics for every
observation key that does not: the images are already in [0, 1] (mm for 'indentation') and are never
normalised, while 'proprio' and 'privileged' may be. This module imports nothing, so the robot's numpy
policy (deploy.numpy_policy) reads it without JAX.
"""
TACTILE_KEY = "pixels/tactile"  # (2, H, W) float32: one image per sensor
PROPRIO_KEY = "proprio"  # (P,) float32: both TCP poses' features, then the goal
PRIVILEGED_KEY = "privileged"  # (Q,) float32: what the critic alone sees (object poses, sensor forces, goal, sizes)
