import numpy as np
import pytest

from dextacwam_ros.core.norm_table import NormTableError, load_norm_table
from dextacwam_ros.layout import load_layout, params_dir


def test_default_table_covers_the_layout_and_roundtrips():
    lay = load_layout()
    t = load_norm_table(params_dir() / "norm_stats_default.yaml", lay)
    assert t.state_q01.shape == (90,) and t.action_q01.shape == (226,)
    s = lay.action.slice("state")
    assert np.array_equal(t.action_q01[s], t.state_q01)
    from dextacwam_ros.model import NormStats

    stats = NormStats(t.state_q01, t.state_q99, t.action_q01, t.action_q99)  # accepted: q99 >= q01 everywhere
    x = np.random.default_rng(0).uniform(t.action_q01, t.action_q99)
    assert np.allclose(stats.denormalize_action(stats.normalize_action(x)), x, atol=1e-5)
    # the identity relative pose sits inside the rel-pose range
    rel = t.action_q01[lay.action.slice("left_rel_pose")], t.action_q99[lay.action.slice("left_rel_pose")]
    ident = np.array([0, 0, 0, 1, 0, 0, 0, 1, 0])
    assert np.all(rel[0] <= ident) and np.all(ident <= rel[1])


def test_wrong_width_is_named(tmp_path):
    p = tmp_path / "bad.yaml"
    src = (params_dir() / "norm_stats_default.yaml").read_text()
    p.write_text(src.replace("q01: [-0.05, -0.05, -0.05, 0.95, -0.05, -0.05, -0.05, 0.95, -0.05]", "q01: [0, 0]", 1))
    with pytest.raises(NormTableError, match="action.left_rel_pose.q01: expected 9 values, got 2"):
        load_norm_table(p, load_layout())
