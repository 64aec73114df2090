"""Test session setup: an isolated ROS domain per run, DDS kept on localhost."""

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

# MuJoCo picks its GL backend when first imported: headless EGL, as dextacwam_ros.sim sets it, also for a test
# module that imports mujoco before the sim package (GLFW with no display cannot render, and its failed
# context then aborts the next renderer in the same process)
os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402

from dextacwam_ros.ros_env import clean_shm_zombies, configure_ros_env  # noqa: E402

# One ROS_DOMAIN_ID per test run (0..101 are valid with default ports; stay in 1..100).
configure_ros_env(domain_id=int(os.environ.get("DEXTACWAM_TEST_DOMAIN", 1 + os.getpid() % 100)))


def pytest_sessionstart(session):
    """Shared-memory files of DDS processes that were killed (earlier runs, a crashed stack) can leave a
    new participant without shared-memory transport, and the stack tests' nodes then receive no images."""
    print(f"fastdds shm clean: {clean_shm_zombies()}")


def pytest_configure(config):
    config.addinivalue_line("markers", "bench: a timing benchmark with thresholds (rates, delays, idle ticks); "
                            "skipped unless selected with -m bench")


# Modules whose tests run several ROS processes that talk over real DDS (a stack, a replay, a bridge). On this
# 2-core machine under load, such a test can fail because one process never receives a stream it is matched
# with, or stops receiving it (docs/architecture.md, decision 6, "a participant that stops receiving"), not
# because of the behaviour under test. These tests run once more after a failure, on a fresh ROS domain; a
# test that fails twice fails the suite, and every rerun is listed in the summary (-rR, scripts/test.sh).
DDS_MODULES = frozenset({
    "test_bringup_orphans", "test_bringup_signals", "test_bringup_vision_only", "test_e2e_stack",
    "test_inference_predicted_tactile", "test_replay_node", "test_sim_eval", "test_sim_executor", "test_sim_node",
    "test_switch_policy", "test_zenoh_bridge_node", "test_zenoh_split", "test_zenoh_split_restart",
})
DDS_RERUNS = 1
RERUN_DOMAIN_KEY = pytest.StashKey[int]()  # the domain a rerun attempt replaced, restored after it


def is_dds_module(module_name: str) -> bool:
    return module_name in DDS_MODULES or module_name.startswith("test_stack_")


def pytest_collection_modifyitems(config, items):
    """Timing thresholds depend on the machine's load: they run only when asked for (-m bench). Tests in the
    DDS modules may run once more after a failure (DDS_MODULES)."""
    import pytest

    bench = "bench" in (config.getoption("-m") or "")
    skip = pytest.mark.skip(reason="timing benchmark: run with -m bench")
    for item in items:
        if "bench" in item.keywords and not bench:
            item.add_marker(skip)
        if is_dds_module(item.module.__name__.rsplit(".", 1)[-1]) and item.get_closest_marker("flaky") is None:
            item.add_marker(pytest.mark.flaky(reruns=DDS_RERUNS))


def shared_fixtures(item) -> list[str]:
    """The fixtures of this project's test files that outlive one test (module, class, package or session scope):
    a rerun gets them as the failed attempt left them (pytest-rerunfailures re-creates only function-scoped ones)."""
    info = getattr(item, "_fixtureinfo", None)
    out = []
    for name, defs in (info.name2fixturedefs.items() if info is not None else ()):
        if defs and defs[-1].scope != "function" and defs[-1].baseid:  # baseid "": pytest's own (tmp_path_factory)
            out.append(name)
    return out


def pytest_runtest_setup(item):
    """A rerun (pytest-rerunfailures counts the attempts in item.execution_count) gets a ROS domain of its own,
    so nothing the failed attempt's processes left in the old domain can reach it, unless it shares a fixture
    with other tests (a stack or bridge pair of the module, started in the old domain); the domain is restored
    after it, for the module's next tests."""
    attempt = getattr(item, "execution_count", 1)
    if attempt > 1:
        old = int(os.environ["ROS_DOMAIN_ID"])
        shared = shared_fixtures(item)
        if shared:
            print(f"\n[rerun] {item.nodeid}: attempt {attempt}, ROS_DOMAIN_ID {old} kept (shared fixtures {shared})",
                  flush=True)
            return
        new = 1 + (old + 36) % 100
        configure_ros_env(domain_id=new)
        item.stash[RERUN_DOMAIN_KEY] = old
        print(f"\n[rerun] {item.nodeid}: attempt {attempt}, ROS_DOMAIN_ID {old} -> {new}", flush=True)


def pytest_runtest_teardown(item, nextitem):
    old = item.stash.get(RERUN_DOMAIN_KEY, None)
    if old is not None:
        configure_ros_env(domain_id=old)
        del item.stash[RERUN_DOMAIN_KEY]


def pytest_runtest_logreport(report):
    """A failed attempt that is rerun leaves no traceback in the summary (-rR lists only its name): print the end
    of it, so a log shows why a test needed its rerun."""
    if report.outcome == "rerun" and report.when == "call":
        text = report.longreprtext.strip().splitlines()
        print(f"\n[rerun] {report.nodeid}: the failed attempt ended with\n" + "\n".join(text[-25:]), flush=True)
