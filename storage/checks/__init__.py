"""Checks of a store: `validate` (every committed record against the schemas, the commits'
digests, the label rows against their depth, scenes' meshes against their supports) and the
data digest that says two stores hold the same bytes. May import schemas and storage's loose
modules.
"""
