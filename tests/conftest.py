"""Test-suite settings: the package's ops are tiny, so torch's intra-op threads only cost time."""

try:  # the layer's own tests run without matplotlib (tests/test_import_isolation.py)
    import matplotlib
except ImportError:  # pragma: no cover
    matplotlib = None
import torch

if matplotlib is not None:
    matplotlib.use("Agg")
torch.set_num_threads(1)
