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


def test_the_model_workers_run_above_ingestion_and_below_the_executor():
    by = {s.name: s for s in stack.NODES}
    for model in ("inference_node", "compressor_node"):
        assert 0 < by[model].process_priority < by[model].spin_priority < by["executor_node"].spin_priority
        assert f"'DEXTACWAM_PROCESS_PRIORITY': '{by[model].process_priority}'" in stack.render_launch()
    for ingest in ("tactile_node", "camera_node"):
        assert 0 < by[ingest].process_priority < by["inference_node"].process_priority
        assert f"'DEXTACWAM_PROCESS_PRIORITY': '{by[ingest].process_priority}'" in stack.render_launch()


def test_bag_replay_publishes_only_the_topics_the_stack_subscribes_to():
    from dextacwam_ros.bringup import replay_topics
    from dextacwam_ros.layout import load_layout, params_dir

    lay = load_layout()
    params = params_dir() / "stack.yaml"
    demo = ROOT / "bags" / "demo"
    chosen = replay_topics(demo, params, {})
    assert lay.topic("camera_raw", view="head") in chosen and lay.topic("joint_states") in chosen
    assert all(t in chosen for t in lay.tactile_topics().values())
    assert all(lay.topic("ee_pose", hand=h) in chosen for h in lay.hands)
    for unused in ("/cameras/left_wrist/image_raw", "/tactile/left/thumb/wrench", "/hands/joint_command_demo"):
        assert unused not in chosen
    # configuring more cameras replays them too
    more = replay_topics(demo, params, {"camera_node": ["cameras:=[head, left_wrist]"]})
    assert "/cameras/left_wrist/image_raw" in more and "/cameras/right_wrist/image_raw" not in more


def test_stack_yaml_node_defaults_and_docs_agree_on_every_dataclass_parameter() -> None:
    import yaml

    from dextacwam_ros.layout import params_dir
    from dextacwam_ros.node_configs import NODE_CONFIGS, node_parameters, render_table

    common = {"latency_window", "gil_switch_interval_s", "layout_file", "health_hold_s"}  # StackNode's own
    data = yaml.safe_load((params_dir() / "stack.yaml").read_text(encoding="utf-8"))
    for node in NODE_CONFIGS:
        declared = {name: default for name, default, _ in node_parameters(node)}
        assert len(declared) == len(node_parameters(node)), f"{node}: a parameter is declared twice"
        for key, value in data.get(node, {}).get("ros__parameters", {}).items():
            assert key in declared or key in common, f"params/stack.yaml {node}.{key}: no such parameter"
            if key in declared:
                assert value == declared[key], f"params/stack.yaml {node}.{key} = {value!r}, the node's default is {declared[key]!r}"
    doc = (Path(stack.__file__).resolve().parent.parent / "docs" / "architecture.md").read_text(encoding="utf-8")
    assert render_table() in doc, "docs/architecture.md parameter table is stale: python -m dextacwam_ros.node_configs --write"
