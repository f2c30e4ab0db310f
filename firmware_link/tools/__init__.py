"""firmware_link's tools, kept apart from the link itself: the ``stereotrav base-sim`` and
``link-ping`` commands (:mod:`.cli`), ``stereotrav bench link`` (:mod:`.bench`) and the generator
of the test vectors the Python and C tests read (``python -m firmware_link.tools.gen_vectors``)."""
