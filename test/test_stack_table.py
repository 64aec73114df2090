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


def _check_yaml_section(where: str, values: dict, nodes: list[str]) -> None:
    """Every key of a ros__parameters section is a parameter of at least one of `nodes`, and equals its
    default in each node that declares it."""
    from dextacwam_ros.node_configs import node_parameters

    for key, value in values.items():
        defaults = {node: dict((n, d) for n, d, _ in node_parameters(node)).get(key, KeyError) for node in nodes}
        declared = {node: d for node, d in defaults.items() if d is not KeyError}
        assert declared, f"{where}.{key}: no such parameter of {nodes}"
        for node, default in declared.items():
            assert value == default, f"{where}.{key} = {value!r}, the {node} default is {default!r}"


def test_stack_yaml_node_defaults_and_docs_agree_on_every_dataclass_parameter() -> None:
    import yaml

    from dextacwam_ros.layout import params_dir
    from dextacwam_ros.node_configs import NODE_CONFIGS, node_parameters, render_table

    assert set(NODE_CONFIGS) == {s.name for s in stack.NODES}, "every node's parameters come from NODE_CONFIGS"
    data = yaml.safe_load((params_dir() / "stack.yaml").read_text(encoding="utf-8"))
    for node in NODE_CONFIGS:
        names = [name for name, _, _ in node_parameters(node)]
        assert len(set(names)) == len(names), f"{node}: a parameter is declared twice"
    for section, values in data.items():
        nodes = list(NODE_CONFIGS) if section == "/**" else [section]
        assert section == "/**" or section in NODE_CONFIGS, f"params/stack.yaml: no node {section!r}"
        _check_yaml_section(f"params/stack.yaml {section}", values.get("ros__parameters", {}), nodes)
    # each NodeSpec's own params file (params/zenoh_bridge.yaml): only that node's parameters, at their defaults
    for s in stack.NODES:
        if s.params:
            own = yaml.safe_load((params_dir() / s.params).read_text(encoding="utf-8"))
            for section, values in own.items():
                _check_yaml_section(f"params/{s.params} {section}", values.get("ros__parameters", {}), [s.name])
    doc = (Path(stack.__file__).resolve().parent.parent / "docs" / "architecture.md").read_text(encoding="utf-8")
    assert render_table() in doc, "docs/architecture.md parameter table is stale: python -m dextacwam_ros.node_configs --write"


def test_the_zenoh_bridge_default_session_file_is_shipped() -> None:
    from dextacwam_ros.bridge.config import BridgeParams

    assert (ROOT / BridgeParams().zenoh_config).is_file()


# Where the package may declare or read a ROS parameter: (file, enclosing function) -> call names.
_PARAM_CALLS = {"declare_parameter", "declare_parameters", "declare", "declare_config", "get_parameter",
                "get_parameters", "get_parameter_or", "get_parameters_by_prefix", "set_parameters"}
_ALLOWED = {
    ("dextacwam_ros/nodes/common.py", "declare_config"): {"declare_parameter", "get_parameter"},
    ("dextacwam_ros/nodes/common.py", "declare_configs"): {"declare_config"},
    ("dextacwam_ros/nodes/common.py", "StackNode.__init__"): {"declare_config"},
}


def _parameter_calls(path: Path) -> list[tuple[str, str, int]]:
    """(enclosing function, call name, line) of every parameter call and undeclared-parameter switch in a file."""
    import ast

    out: list[tuple[str, str, int]] = []

    def visit(node: ast.AST, scope: str) -> None:
        for child in ast.iter_child_nodes(node):
            inner = scope
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                inner = f"{scope}.{child.name}" if scope else child.name
            if isinstance(child, ast.Call):
                f = child.func
                name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
                if name in _PARAM_CALLS:
                    out.append((scope, name, child.lineno))
                for kw in child.keywords:
                    if kw.arg in ("allow_undeclared_parameters", "automatically_declare_parameters_from_overrides"):
                        out.append((scope, kw.arg, child.lineno))
            visit(child, inner)

    visit(ast.parse(path.read_text(encoding="utf-8")), "")
    return out


def test_no_node_declares_a_parameter_by_hand() -> None:
    """Every ROS parameter is declared from its dataclass through node_configs.NODE_CONFIGS: the only
    declare_parameter / get_parameter calls are in nodes/common.declare_config."""
    bad = []
    for path in sorted((ROOT / "dextacwam_ros").rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        for scope, name, line in _parameter_calls(path):
            if name not in _ALLOWED.get((rel, scope), set()):
                bad.append(f"{rel}:{line} {scope or '<module>'}: {name}(...)")
    assert not bad, "parameters declared outside node_configs.NODE_CONFIGS:\n" + "\n".join(bad)


def test_each_node_module_keys_its_parameters_by_its_node_table_name() -> None:
    """A node names itself (super().__init__) as its NodeSpec; a StackNode's configs start with COMMON."""
    import ast

    from dextacwam_ros.node_configs import COMMON, NODE_CONFIGS

    for s in stack.NODES:
        tree = ast.parse((ROOT / (s.module.replace(".", "/") + ".py")).read_text(encoding="utf-8"))
        classes = [c for c in tree.body if isinstance(c, ast.ClassDef)
                   and any(isinstance(b, ast.Name) and b.id in ("StackNode", "Node") for b in c.bases)]
        assert len(classes) == 1, f"{s.module}: one node class expected"
        names = [a.value for c in ast.walk(classes[0]) if isinstance(c, ast.Call)
                 and isinstance(c.func, ast.Attribute) and c.func.attr == "__init__"
                 for a in c.args[:1] if isinstance(a, ast.Constant)]
        assert names == [s.name], f"{s.module}: super().__init__({names}) is not its node name {s.name!r}"
        is_stack_node = classes[0].bases[0].id == "StackNode"
        assert (NODE_CONFIGS[s.name][:len(COMMON)] == COMMON) == is_stack_node, s.name


def test_nodes_declare_exactly_their_node_configs_parameters_at_runtime() -> None:
    """Build the nodes that need no model in-process (this test's isolated ROS domain) and list what they
    declared: ROS's own parameters plus node_parameters(node), nothing else."""
    import importlib

    import rclpy
    from rclpy.node import Node
    from zenoh_harness import free_port

    from dextacwam_ros.node_configs import node_parameters

    exes = {"camera_node": "CameraNode", "tactile_node": "TactileNode", "executor_node": "ExecutorNode",
            "monitor_node": "MonitorNode", "zenoh_bridge": "ZenohBridge"}
    specs = {s.name: s for s in stack.NODES}
    rclpy.init(args=["--ros-args", "-p", f"zenoh_listen:=tcp/127.0.0.1:{free_port()}"])
    try:
        probe = Node("parameter_probe")
        builtin = set(probe._parameters)
        probe.destroy_node()
        for exe, cls_name in exes.items():
            node = getattr(importlib.import_module(specs[exe].module), cls_name)()
            try:
                declared = set(node._parameters) - builtin
                expected = {name for name, _, _ in node_parameters(exe)}
                assert declared == expected, f"{exe}: by hand {sorted(declared - expected)}, missing {sorted(expected - declared)}"
                for name, default, _ in node_parameters(exe):
                    if name != "zenoh_listen":
                        assert node.get_parameter(name).value == default, f"{exe}.{name}"
            finally:
                if hasattr(node, "on_shutdown"):
                    node.on_shutdown()
                node.destroy_node()
    finally:
        rclpy.try_shutdown()


def test_node_params_take_the_nodes_section_over_the_common_one(tmp_path):
    from dextacwam_ros.bringup import node_params

    f = tmp_path / "p.yaml"
    f.write_text("/**:\n  ros__parameters: {a: 1, b: 2}\nsim_node:\n  ros__parameters: {b: 3}\n")
    assert node_params(f, "sim_node") == {"a": 1, "b": 3}
    assert node_params(f, "sim_node", ["a:=5"]) == {"a": 5, "b": 3}  # an override wins over both sections
    assert node_params(f, "executor_node") == {"a": 1, "b": 2}  # a node without its own section: the common one
