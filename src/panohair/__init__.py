"""panohair: hair-strand synthesis on volumetric heads (an implementation of PanoHair).

The package follows the paper's pipeline; each sub-package is one stage (see DESIGN.md):
geometry, render, supervision, teachers, student, train, extract, volume, strands, io, eval,
invert, viewer.
"""

__version__ = "0.1.0"
