"""The fixed-point disparity format: conversions agree and round-trip."""

import numpy as np
import pytest

from perception import disparity as fmt


def test_float_round_trip_keeps_quarter_steps_and_nan():
    d = np.array([[0.0, 1.0625, 63.9375], [np.nan, np.inf, -1.0]])
    fx = fmt.from_float(d)
    assert fx.dtype == np.int16
    assert fx[0].tolist() == [0, 17, 1023]
    assert (fx[1] == fmt.INVALID).all()
    back = fmt.to_float(fx)
    np.testing.assert_allclose(back[0], d[0])
    assert np.isnan(back[1]).all()


def test_kitti_png_round_trip():
    fx = np.array([[16, 0, fmt.INVALID, 1000]], np.int16)
    png = fmt.to_kitti_png16(fx)
    assert png.tolist() == [[256, 0, 0, 16000]]
    again = fmt.from_kitti_png16(png)
    assert again.tolist() == [[16, fmt.INVALID, fmt.INVALID, 1000]]


def test_depth_disparity_inverse():
    z = np.array([[0.5, 2.0, 0.0]])
    d = fmt.depth_to_disparity(z, f_px=441.0, baseline_m=0.075)
    assert d[0, 2] == fmt.INVALID
    np.testing.assert_allclose(fmt.to_float(d)[0, :2], [66.15, 16.5375], atol=1 / fmt.DPP)
    zz = fmt.disparity_to_depth(d, 441.0, 0.075)
    np.testing.assert_allclose(zz[0, :2], [0.5, 2.0], rtol=2e-3)
    assert np.isnan(zz[0, 2])


def test_wrong_dtype_is_refused():
    with pytest.raises(TypeError, match="int16"):
        fmt.to_float(np.zeros((2, 2), np.float32))
