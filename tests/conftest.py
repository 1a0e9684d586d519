"""Test configuration: one thread (small-network work collapses 30-100x with two threads on two busy cores)."""
import torch

torch.set_num_threads(1)
