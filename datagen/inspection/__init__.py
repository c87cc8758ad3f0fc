"""Looking at a store: `datagen audit` (lifting labelled grasps in simulation) and `datagen
report` (an offline HTML page of figures and overlays). May import every layer.
"""
