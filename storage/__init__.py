"""The store: opening one by URL, writing and committing objects and scenes, reading and
validating them, and the loaders (dense targets, input transforms, torch datasets). Imports
only ``schemas``."""
