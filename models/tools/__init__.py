"""models' tools, kept apart from the classifier pipeline (dataset -> train -> export -> runtime):
the ``stereotrav train`` / ``evaluate`` / ``learning-curve`` front end (:mod:`.cli`) and
``stereotrav bench model`` (:mod:`.bench`)."""
