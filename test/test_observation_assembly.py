import numpy as np
import pytest

from dextacwam_ros.core.observation import ObservationIncomplete, check_fresh, match_within, newest_pair, require_finite
from dextacwam_ros.core.sync import StampBuffer

MS = 1_000_000


def test_camera_frame_must_be_within_one_frame_period_of_t_obs():
    buf = StampBuffer[str](10)
    for k in range(5):
        buf.push(1000 * MS + k * 33 * MS, f"f{k}")
    assert match_within(buf, 1100 * MS, 33 * MS, "head").item == "f3"  # 1099 ms
    with pytest.raises(ObservationIncomplete, match="head: NOT_SYNCHRONISED: nearest message is 68.0 ms"):
        match_within(buf, 1200 * MS, 33 * MS, "head")
    with pytest.raises(ObservationIncomplete, match="wrist: NO_DATA"):
        match_within(StampBuffer[str](3), 0, 33 * MS, "wrist")


def test_newest_pair_takes_the_newest_synchronised_left_right_latents():
    left, right = StampBuffer[int](10), StampBuffer[int](10)
    for t in (100, 133, 166, 200):
        left.push(t * MS, t)
    for t in (100, 133, 166):  # right hand lags one frame
        right.push(t * MS, t)
    t_obs, (ml, mr) = newest_pair([left, right], ["left", "right"], 10 * MS)
    assert (t_obs, ml.item, mr.item) == (166 * MS, 166, 166)


def test_stale_and_non_finite_are_refused_with_the_stream_named():
    with pytest.raises(ObservationIncomplete, match="observation: STALE: t_obs is 700 ms old"):
        check_fresh(0, 700 * MS, 500 * MS)
    check_fresh(0, 400 * MS, 500 * MS)
    with pytest.raises(ObservationIncomplete, match=r"joint_states: NON_FINITE: value at index \[2\]"):
        require_finite("joint_states", np.array([0.0, 1.0, np.nan]))
