"""models' tools, kept apart from the classifier pipeline (dataset -> train -> export -> runtime):
the ``stereotrav train`` / ``evaluate`` / ``learning-curve`` front end (:mod:`.cli`) and
``stereotrav bench model`` (:mod:`.bench`).

The model card's library stays in ``models/``: :mod:`models.report` (error tables by distance
and kind) and :mod:`models.plots` (learning curve, error and DET figures) are what
:mod:`models.operating` -- the operating point stored in every model -- and these commands
build on, and a pipeline module must not import from a tool.
"""
