"""Simulated world for stereotrav (PyBullet, headless): stereo rig with ground truth, labelled
datasets, and a drivable differential-drive robot.

- :class:`~robot.sim.world.SimWorld`: a :class:`~robot.sim.scene.SceneSpec` built in a private
  ``p.DIRECT`` client; ``step(dt, v, w)``, ``pose()``, ``odometry()``, ``render_stereo()``,
  ``contacts()``, ``corridor(width)``.
- :class:`~robot.sim.rig.RigConfig`: the exactly rectified stereo rig (OAK-D-like default) and its
  :class:`~perception.calibration.StereoCalibration`.
- :mod:`robot.sim.dataset`: ``stereotrav dataset sim`` (folder layout in ``DATASET.md``).
- :mod:`robot.sim.camera`: the ``sim://`` camera backend; :mod:`robot.sim.worlds`: seeded worlds.

PyBullet is imported by the submodules, not here, so ``import robot.sim`` stays cheap.
"""
