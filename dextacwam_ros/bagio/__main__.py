"""python -m dextacwam_ros.bagio BAG: list a bag's topics and check it against the stack's expected inputs."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from dextacwam_ros.bagio.errors import BagError
from dextacwam_ros.bagio.reader import open_bag
from dextacwam_ros.layout import load_layout


def expected_inputs(lay) -> dict[str, tuple[str, ...]]:  # noqa: ANN001 - Layout
    """Input stream -> acceptable topic names (raw or compressed) from the layout."""
    out: dict[str, tuple[str, ...]] = {}
    for v in lay.cameras:
        out[f"camera {v}"] = (lay.topic("camera_raw", view=v), lay.topic("camera_compressed", view=v))
    for (h, f), t in lay.tactile_topics().items():
        out[f"tactile {h}/{f}"] = (t, t + "/compressed")
    out["joint states"] = (lay.topic("joint_states"),)
    for h in lay.hands:
        out[f"EE pose {h}"] = (lay.topic("ee_pose", hand=h),)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dextacwam_ros.bagio", description=__doc__)
    ap.add_argument("bag")
    ap.add_argument("--layout", default=None, help="layout YAML (default: params/layout.yaml)")
    args = ap.parse_args(argv)
    lay = load_layout(args.layout)
    try:
        bag = open_bag(args.bag)
    except BagError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    with bag:
        dur = bag.duration_ns / 1e9
        print(f"{bag.path}: {bag.message_count} messages, {dur:.2f} s, {len(bag.topics())} topics")
        for t, i in sorted(bag.topics().items()):
            rate = f"{i.count / dur:6.1f} Hz" if dur > 0 else "   -   "
            flag = f"  UNKNOWN TYPE: {bag.unknown_topics[t]}" if t in bag.unknown_topics else ""
            print(f"  {t:48s} {i.msgtype:36s} {i.count:7d} {rate}{flag}")
        for k, v in bag.custom_data.items():
            print(f"  custom_data {k} = {v[:100]}")
        missing = []
        print("stack inputs (params/layout.yaml topics):")
        for stream, names in expected_inputs(lay).items():
            hit = next((n for n in names if n in bag.topics()), None)
            print(f"  {'ok     ' if hit else 'MISSING'} {stream:22s} {hit or ' or '.join(names)}")
            if not hit:
                missing.append(stream)
        js = lay.topic("joint_states")
        if js in bag.topics() and js not in bag.unknown_topics:
            msg = next(bag.messages([js])).decode()
            absent = [n for n in lay.all_joint_names if n not in set(msg.name)]
            print(f"  joint names: {len(lay.all_joint_names) - len(absent)}/{len(lay.all_joint_names)} layout joints present"
                  + (f"; missing {absent[:6]}{'...' if len(absent) > 6 else ''} (map them in params/layout.yaml joints.*.names)"
                     if absent else ""))
    return 1 if missing else 0


if __name__ == "__main__":
    sys.exit(main())
