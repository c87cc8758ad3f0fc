"""`datagen bench`: throughput, phase floors, scaling, the loader and the scan-like stratum, each
against a baseline measured in the same run. May import every layer and datagen's run modules.
"""
