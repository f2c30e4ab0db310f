"""perception's tools: the command-line front ends, benchmarks, evaluations and analytic scenes.

Nothing in the perception pipeline imports from here; the tools build on it.

- :mod:`.cli` (``stereotrav disparity``, ``demo``), :mod:`.analyze` (``stereotrav analyze``),
  :mod:`.camera_cli` (``stereotrav record``, ``camera``, ``calibrate``), :mod:`.images` (image
  files in and out for them);
- :mod:`.bench_stereo`, :mod:`.bench_replay`, :mod:`.bench_terrain`, :mod:`.bench_fusion`
  (``stereotrav bench stereo|replay|terrain|fusion``), :mod:`.machine` (what a benchmark ran on);
- :mod:`.fusion_eval` (``stereotrav fusion-eval``: the fusion map scored against sim truth);
- :mod:`.scenes`: ray-cast analytic floors, boxes and pits with exact labels, for the tests
  and ``bench terrain``.
"""
