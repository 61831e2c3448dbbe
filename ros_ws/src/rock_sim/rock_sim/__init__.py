"""Synthetic fractured-cliff field site: generator, renderer, ground truth."""
