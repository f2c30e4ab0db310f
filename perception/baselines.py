"""OpenCV's StereoBM and StereoSGBM with stereotrav's output conventions, for comparison."""

from __future__ import annotations

import cv2
import numpy as np

from . import disparity as fmt
from .errors import InputError
from .stereo import StereoParams, prepare_pair


def make_opencv_matcher(method: str, disparity_range: int = 64, min_disparity: int = 0):
    """StereoBM (block 15) or StereoSGBM MODE_SGBM_3WAY (block 5), the benchmark baselines."""
    num = int(np.ceil(disparity_range / 16) * 16)
    if method == "bm":
        m = cv2.StereoBM_create(numDisparities=num, blockSize=15)
        m.setMinDisparity(min_disparity)
        return m
    if method == "sgbm":
        block = 5
        return cv2.StereoSGBM_create(
            minDisparity=min_disparity, numDisparities=num, blockSize=block,
            P1=8 * block * block, P2=32 * block * block, disp12MaxDiff=1,
            uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
            mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
        )
    raise InputError(f"unknown OpenCV method {method!r}; use 'bm' or 'sgbm'")


def match_opencv(left, right, method: str, disparity_range: int = 64, min_disparity: int = 0,
                 matcher=None) -> np.ndarray:
    """Run an OpenCV matcher and return our fixed-point format (OpenCV also uses x16)."""
    params = StereoParams(min_disparity=min_disparity, disparity_range=max(disparity_range, 2))
    left, right = prepare_pair(left, right, params)
    m = matcher or make_opencv_matcher(method, disparity_range, min_disparity)
    raw = m.compute(left, right)
    out = raw.astype(np.int16, copy=True)
    out[raw < min_disparity * fmt.DPP] = fmt.INVALID
    return out
