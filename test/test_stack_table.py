"""The node table drives setup.py, the bring-up and the launch file: check they agree."""

import re
from pathlib import Path

from dextacwam_ros import stack

ROOT = Path(__file__).resolve().parent.parent


def test_launch_file_is_generated_from_the_node_table():
    committed = (ROOT / "launch" / "dextacwam.launch.py").read_text(encoding="utf-8")
    assert committed == stack.render_launch(), "run: python -m dextacwam_ros.stack --write-launch"


def test_every_core_node_is_in_the_launch_file_with_its_thread_budget():
    text = stack.render_launch()
    launched = re.findall(r"executable='([a-z_]+)'", text)
    assert launched == [s.name for s in stack.NODES if s.core or s.name == "bag_replay"]
    assert [s.name for s in stack.core_nodes()] == [
        "executor_node", "inference_node", "compressor_node", "tactile_node", "camera_node"]


def test_console_scripts_cover_every_node_module():
    scripts = dict(e.split(" = ") for e in stack.console_scripts())
    for s in stack.NODES:
        assert scripts[s.name] == f"{s.module}:main"
        assert (ROOT / (s.module.replace(".", "/") + ".py")).is_file()
