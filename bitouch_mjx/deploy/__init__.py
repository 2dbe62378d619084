"""Running a trained policy on the real robot.

    numpy_policy  an exported actor in plain numpy (no JAX on the robot's PC)
    export        checkpoint → that .npz (python -m bitouch_mjx.export_policy)

Still to come: the MG400 TCP/IP client, the camera loop and the real-to-sim GAN.
"""
