"""`datagen evaluate`: simulated grasp trials of one object and of clutter under the named
protocols, the policies, and the reference network with its checkpoints (SPEC §13-§13a). May
import every layer.
"""
