import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import warnings

import torch

torch.set_num_threads(1)
warnings.filterwarnings("ignore", message=".*Adroit.*")
