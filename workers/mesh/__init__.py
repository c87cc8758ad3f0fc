"""Mesh preparation: reading a source, repairing and fusing it into one watertight body, rescaling
it, and its quasi-static stable poses (SPEC §1-§2). May import schemas only.
"""
