"""Test-suite settings: the package's ops are tiny, so torch's intra-op threads only cost time."""

import matplotlib
import torch

matplotlib.use("Agg")
torch.set_num_threads(1)
