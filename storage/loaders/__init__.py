"""Loaders for training code: dense targets from label rows, the network's input transforms and
depth noise, and the PyTorch dataset and adapter over a store's views. May import schemas and
storage's loose modules (the reader, the layout).
"""
