"""The robot's tools, beside the loop rather than in it: benchmarks (``stereotrav bench loop``,
``soak``, ``depth``, ``sim``, ``live``), ``stereotrav replay-check`` on a recorded run, and the
``stereotrav dataset sim`` / ``dataset sheet`` front end with its contact sheet. Nothing in the
on-board path imports this package.
"""
