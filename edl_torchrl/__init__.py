"""edl_torchrl: unsupervised skill discovery as composable TorchRL components."""
__version__ = "0.1.0"
