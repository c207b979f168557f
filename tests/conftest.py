import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering (robosuite, record_video)

import warnings

import torch

torch.set_num_threads(1)
warnings.filterwarnings("ignore", message=".*Adroit.*")
