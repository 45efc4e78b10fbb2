#!/usr/bin/env python3
"""An arm run's 3D view, read with the official Python mcap reader and its protobuf decoder (not our
code): the `/tf` (foxglove.FrameTransforms) and `/arm/scene` (foxglove.SceneUpdate) channels.

Prints JSON: {"tf": {"messages", "schema", "children": [...], "roots": [...], "unresolved": n,
"first_stamp_ns", "last_stamp_ns"}, "scene": {"messages", "schema", "arrows_last", "max_arrows",
"cubes_last", "lines_last_points"}}. "roots" are the frames every transform's parent chain ends in
(one, the URDF's root, when the tree is whole); "unresolved" counts transforms whose chain loops.
Usage: scene_check.py FILE.mcap
"""
import json
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def main(path):
    out = {"tf": {"messages": 0, "children": set(), "roots": set(), "unresolved": 0, "schema": None},
           "scene": {"messages": 0, "max_arrows": 0, "schema": None}}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(topics=["/tf", "/arm/scene"]):
            if channel.topic == "/tf":
                t = out["tf"]
                t["schema"] = schema.name
                t["messages"] += 1
                parent = {x.child_frame_id: x.parent_frame_id for x in decoded.transforms}
                for child in parent:
                    t["children"].add(child)
                    seen, frame = set(), child
                    while frame in parent:
                        if frame in seen:
                            t["unresolved"] += 1
                            break
                        seen.add(frame)
                        frame = parent[frame]
                    else:
                        t["roots"].add(frame)
                stamp = decoded.transforms[0].timestamp
                ns = stamp.seconds * 1_000_000_000 + stamp.nanos
                t.setdefault("first_stamp_ns", ns)
                t["last_stamp_ns"] = ns
                t["publish_time_matches"] = t.get("publish_time_matches", True) and ns == message.publish_time
            else:
                s = out["scene"]
                s["schema"] = schema.name
                s["messages"] += 1
                e = decoded.entities[0]
                s["arrows_last"] = len(e.arrows)
                s["max_arrows"] = max(s["max_arrows"], len(e.arrows))
                s["cubes_last"] = len(e.cubes)
                s["lines_last_points"] = len(e.lines[0].points) if e.lines else 0
                s["frame_id"] = e.frame_id
    out["tf"]["children"] = sorted(out["tf"]["children"])
    out["tf"]["roots"] = sorted(out["tf"]["roots"])
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main(sys.argv[1])
