"""Speed of the MuJoCo robot (dextacwam_ros.sim), ROS-free: CPU seconds per simulated second, by stage.

    taskset -c 0 python -m benchmarks.bench_sim [--seconds 10] [--cameras head left_wrist right_wrist]

Runs an episode at the layout rate with every sensor at 30 Hz: the left hand presses its finger pads
on the table for the middle half (five fingertips in contact), the right hand sweeps over the table.
Stage times are process CPU time (every thread of the process: the renderer's included), so the
figures hold on a busy machine; `real_time_factor` = simulated seconds per CPU second, the speed on
one core of its own.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import dextacwam_ros.sim  # noqa: F401 - MUJOCO_GL before mujoco
from dextacwam_ros.core import se3
from dextacwam_ros.sim.config import SimParams
from dextacwam_ros.sim.world import SimRobot, home_pose

R_PADS_DOWN = np.stack([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]], axis=-1) @ se3.so3_exp(np.array([-0.08, 0.0, 0.0]))


def run(seconds: float, cameras: list[str], hw: tuple[int, int]) -> dict:
    sim = SimRobot(SimParams(cameras=cameras, camera_height=hw[0], camera_width=hw[1]))
    n = int(round(seconds * sim.lay.rate_hz))
    cpu = {"physics": 0.0, "cameras": 0.0, "tactile_and_state": 0.0}
    in_contact = []
    sim.observe()  # the renderer's start-up is not part of the steady state
    wall0, cpu0 = time.perf_counter(), time.process_time()
    for k in range(n):
        s = k / n
        z = 0.06 if s < 0.25 or s > 0.75 else 0.030
        sim.set_ee_target("left", se3.make_pose(R_PADS_DOWN, np.array([0.30, 0.25, z])))
        T = home_pose(1)
        T[:3, 3] += np.array([0.1 * np.sin(2 * np.pi * s), 0.05, -0.1])
        sim.set_ee_target("right", T)
        t = time.process_time()
        sim.step()
        t1 = time.process_time()
        obs = sim.observe(images=False)  # wrenches, taxel depths, joint states
        t_state = time.process_time()
        cams = {}
        if sim._renderer is not None:
            for v in sim.cameras:
                sim._renderer.update_scene(sim.data, camera=v)
                cams[v] = sim._renderer.render()
        t2 = time.process_time()
        tac = {k_: sim.tactile_renderers[k_].render(obs.contacts[k_], sim.frame) for k_ in sim.fingers}
        t3 = time.process_time()
        cpu["physics"] += t1 - t
        cpu["cameras"] += t2 - t_state
        cpu["tactile_and_state"] += (t3 - t2) + (t_state - t1)
        in_contact.append(sum(c.active for c in obs.contacts.values()))
        assert len(tac) == len(sim.fingers)
    wall, total = time.perf_counter() - wall0, time.process_time() - cpu0
    sim_s = n / sim.lay.rate_hz
    return {
        "simulated_s": sim_s, "cameras": list(sim.cameras), "camera_hw": list(hw), "physics_dt_ms": sim.model.opt.timestep * 1e3,
        "cpu_s_per_sim_s": round(total / sim_s, 3), "real_time_factor_one_core": round(sim_s / total, 2),
        "wall_real_time_factor": round(sim_s / wall, 2),
        "per_frame_ms": {k: round(v / n * 1e3, 2) for k, v in cpu.items()},
        "camera_ms_per_frame_each": round(cpu["cameras"] / n / max(len(sim.cameras), 1) * 1e3, 2),
        "fingertips_in_contact_mean": round(float(np.mean(in_contact)), 2), "blowup_resets": sim.counters["blowup_resets"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--cameras", nargs="*", default=["head"])
    ap.add_argument("--hw", type=int, nargs=2, default=[240, 320])
    a = ap.parse_args()
    print(json.dumps(run(a.seconds, a.cameras, (a.hw[0], a.hw[1])), indent=1))


if __name__ == "__main__":
    main()
