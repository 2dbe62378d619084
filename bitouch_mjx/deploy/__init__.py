"""Running a trained policy on the real robot.

    numpy_policy  an exported actor in plain numpy (no JAX on the robot's PC)
    export        checkpoint → that .npz (python -m bitouch_mjx.export_policy)
    mg400         a Dobot MG400 client: dashboard, queued and streamed moves, the 8 ms feedback packets

Still to come: the loop that turns the policy's TCP-frame actions into MG400 moves, the camera loop and
the real-to-sim GAN.
"""
