import pytest

from dextacwam_ros.layout import LayoutError, layout_from_dict, load_layout


def test_layout_action_slices_match_authors_bimanual_layout():
    lay = load_layout()
    assert lay.action.slice("force") == slice(0, 60)
    assert lay.action.slice("arm_joints") == slice(60, 74)
    assert lay.action.slice("hand_targets") == slice(74, 118)
    assert lay.action.slice("left_rel_pose") == slice(118, 127)
    assert lay.action.slice("right_rel_pose") == slice(127, 136)
    assert lay.action.width == 226
    assert lay.state.width == 90


def test_layout_finger_order_and_topics():
    lay = load_layout()
    assert lay.finger_index("left", "thumb") == 0
    assert lay.finger_index("right", "pinky") == 9
    assert lay.topic("tactile_raw", hand="right", finger="ring") == "/tactile/right/ring/image_raw"
    assert len(lay.tactile_topics()) == 10
    assert len(lay.all_joint_names) == 58
    assert len(set(lay.all_joint_names)) == 58


def test_layout_rejects_inconsistent_widths():
    d = dict(load_layout().raw)
    d["action_layout"] = [dict(b) for b in d["action_layout"]]
    d["action_layout"][0]["width"] = 59
    with pytest.raises(LayoutError, match="action.force has width 59, expected 60"):
        layout_from_dict(d)


def test_layout_unknown_block_is_named():
    with pytest.raises(LayoutError, match="no block named 'gripper'"):
        load_layout().action.slice("gripper")
