#!/usr/bin/env python3
"""Validate a flexjoint MCAP file with the official Python `mcap` reader (not our code).

Reads the summary, decodes every message of every channel (ROS 2 CDR via mcap-ros2-support, with
the schema text alone; protobuf for /log, foxglove.Log, from the file's own descriptor set via
mcap-protobuf-support), and prints per channel: message count, sequence range,
gaps, time-order violations, the decoded field names of the first message, the log-time span and
the steps between consecutive header stamps (min/p50/max). A CDR message whose decoded
`header.stamp` differs from its record's publish_time is a problem. Exit 1 on any inconsistency.
Usage: mcap_check.py FILE.mcap            (a finished file)
       mcap_check.py FILE.mcap --recover  (a file cut short by a crash: read records in order until
                                           the cut, count the messages of the complete chunks)
"""
import json
import sys

from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory


class JsonDecoderFactory(McapDecoderFactory):
    def decoder_for(self, message_encoding, schema):
        if message_encoding == "json":
            return lambda data: json.loads(data)
        return None


def main(path, series=()):
    """series: "topic.field" names whose values are returned in order (out["series"]); a per-joint
    field gives its list of the joints in use, "topic.field[i]" its element i (as Foxglove's
    message paths write it)."""
    problems = []
    wanted = {}
    for name in series:
        topic, field = name.split(".", 1)
        wanted.setdefault(topic, []).append(field)
    out_series = {name: [] for name in series}
    out = {"channels": {}, "metadata": {}, "attachments": []}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[Ros2DecoderFactory(), ProtobufDecoderFactory(), JsonDecoderFactory()])
        summary = reader.get_summary()
        if summary is None:
            print(json.dumps({"error": "no summary"}))
            return 1
        counts = summary.statistics.channel_message_counts
        per = {}
        # Every declared channel, also those without messages (e.g. the 1 Hz timing in lockstep).
        for channel in summary.channels.values():
            schema = summary.schemas.get(channel.schema_id)
            per[channel.topic] = {
                "id": channel.id, "messages": 0, "first_seq": None, "last_seq": None, "gaps": 0,
                "log_time_disorder": 0, "publish_after_log": 0, "schema": schema.name if schema else None,
                "fields": None, "last_log_time": 0, "first_log_time": None, "header_stamps": [],
            }
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            c = per[channel.topic]
            if c["fields"] is None:
                if isinstance(decoded, dict):
                    c["fields"] = list(decoded.keys())
                elif hasattr(decoded, "DESCRIPTOR"):  # a protobuf message
                    c["fields"] = [f.name for f in decoded.DESCRIPTOR.fields]
                else:
                    c["fields"] = [s for s in getattr(decoded, "__slots__", [])]
            for field in wanted.get(channel.topic, []):
                name, index = field, None
                if field.endswith("]") and "[" in field:
                    name, index = field[:-1].split("[")
                    index = int(index)
                value = decoded.get(name) if isinstance(decoded, dict) else getattr(decoded, name)
                if index is not None:
                    value = value[index] if index < len(value) else None
                out_series[f"{channel.topic}.{field}"].append(value)
            if c["first_log_time"] is None:
                c["first_log_time"] = message.log_time
            header = getattr(decoded, "header", None)
            if header is not None:
                stamp = header.stamp.sec * 10**9 + header.stamp.nanosec
                c["header_stamps"].append(stamp)
                if stamp != message.publish_time:
                    problems.append(f"{channel.topic}: header stamp {stamp} != publish_time {message.publish_time}")
            elif channel.message_encoding == "cdr":
                problems.append(f"{channel.topic}: a CDR message without a std_msgs/Header")
            seq = message.sequence
            if c["last_seq"] is not None and channel.topic != "/log":
                c["gaps"] += max(0, (seq - c["last_seq"] - 1) % 2**32)
            if c["first_seq"] is None:
                c["first_seq"] = seq
            c["last_seq"] = seq
            c["messages"] += 1
            if message.log_time < c["last_log_time"]:
                c["log_time_disorder"] += 1
            c["last_log_time"] = message.log_time
            if message.publish_time > message.log_time and channel.topic != "/log":
                c["publish_after_log"] += 1
            if message.log_time < 1_600_000_000 * 10**9:
                problems.append(f"{channel.topic}: log_time {message.log_time} is not a Unix time of this decade")
        for topic, c in per.items():
            if counts.get(c["id"], 0) != c["messages"]:
                problems.append(f"{topic}: statistics say {counts.get(c['id'])}, decoded {c['messages']}")
            if c["log_time_disorder"]:
                problems.append(f"{topic}: {c['log_time_disorder']} messages out of log_time order")
            if c["publish_after_log"]:
                problems.append(f"{topic}: {c['publish_after_log']} messages published after they were logged")
            c["log_span_ns"] = c["last_log_time"] - c["first_log_time"] if c["messages"] else None
            stamps = c.pop("header_stamps")
            steps = sorted(b - a for a, b in zip(stamps, stamps[1:]))
            c["header_step_ns"] = {"min": steps[0], "p50": steps[len(steps) // 2], "max": steps[-1]} if steps else None
            del c["last_log_time"], c["first_log_time"]
        out["channels"] = per
        for m in reader.iter_metadata():
            out["metadata"][m.name] = dict(m.metadata)
        for a in reader.iter_attachments():
            out["attachments"].append(a.name)
    out["series"] = {k: [None if isinstance(v, float) and v != v else v for v in vals] for k, vals in out_series.items()}
    out["problems"] = problems
    print(json.dumps(out, indent=1))
    return 1 if problems else 0


def recover(path):
    """Stream the records of a truncated file; count the messages (the reader decompresses each
    complete chunk) until the first incomplete record, where the crash cut the file."""
    from mcap.stream_reader import StreamReader
    from mcap.records import Channel, Message
    channels, per, error = {}, {}, None
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message):
                    topic = channels.get(record.channel_id, str(record.channel_id))
                    per[topic] = per.get(topic, 0) + 1
        except Exception as e:  # the cut: an incomplete record at the end of the file
            error = f"{type(e).__name__}: {e}"
    print(json.dumps({"messages": per, "stopped_at": error, "problems": []}))
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[2] == "--recover":
        sys.exit(recover(sys.argv[1]))
    series = sys.argv[sys.argv.index("--series") + 1].split(",") if "--series" in sys.argv else ()
    sys.exit(main(sys.argv[1], series))
