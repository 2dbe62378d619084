"""Running a trained policy on the real robot.

    numpy_policy  an exported actor in plain numpy (no JAX on the robot's PC)
    export        checkpoint → that .npz (python -m bitouch_mjx.export_policy)
    mg400         a Dobot MG400 client: dashboard, queued and streamed moves, the 8 ms feedback packets
    camera        the TacTip camera's frames prepared as the original's pipeline (crop, resize, threshold)
    gan           pix2pix real-to-sim translation (U-Net generator, PatchGAN, LSGAN + 100 L1), Flax + optax

Trained by python -m bitouch_mjx.train_gan on paired real/sim images, which only the robot can collect.
Still to come: the loop that builds the policy's observation on the robot and turns its TCP-frame actions
into MG400 moves.
"""
