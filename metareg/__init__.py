"""metareg: 3D Meta-Registration in pure PyTorch."""

__version__ = "0.1.0"
