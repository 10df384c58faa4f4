"""Shared test settings: small torch thread count, ROS field checks on."""

import os

import torch

os.environ.setdefault('ROS_PYTHON_CHECK_FIELDS', '1')
os.environ.setdefault('MUJOCO_GL', 'disable')
torch.set_num_threads(1)
