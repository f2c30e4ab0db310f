"""Perception: everything between a rectified stereo pair and a traversability verdict.

The fixed-point stereo matcher (`perception.stereo`), the disparity format shared by every
stage (`perception.disparity`), and later the v-disparity ground model, the features the
classifier reads, the colour/depth fusion map and the camera sources. Nothing here imports
from `models` or `robot`.
"""
