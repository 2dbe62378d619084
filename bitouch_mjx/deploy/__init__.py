"""Running a trained policy on the real robot.

    numpy_policy  an exported actor in plain numpy (no JAX on the robot's PC)
    export        checkpoint → that .npz (python -m bitouch_mjx.export_policy)
    mg400         a Dobot MG400 client: dashboard, queued and streamed moves, the 8 ms feedback packets
    camera        the TacTip camera's frames prepared as the original's pipeline (crop, resize, threshold)
    gan           pix2pix real-to-sim translation (U-Net generator, PatchGAN, LSGAN + 100 L1), Flax + optax
    arms          Dobot poses ↔ the env's world TCP poses, and actions → the next Dobot targets, as in training

Trained by python -m bitouch_mjx.train_gan on paired real/sim images, which only the robot can collect.
Still to come: the loop itself (camera → GAN → policy → arms at 10 Hz), which also needs each task's goal
observation on the robot.
"""
