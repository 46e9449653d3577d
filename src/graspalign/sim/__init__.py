"""MuJoCo simulation of the paper's evaluation (Section 4): scenes, Kinect model, gripper, physical trials.

Requires the ``[sim]`` extra (mujoco). The core package never imports this subpackage.
"""
