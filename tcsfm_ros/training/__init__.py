"""Offline training loop, single or multi-GPU via torchrun (not implemented yet)."""
