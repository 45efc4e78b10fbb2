#!/usr/bin/env python3
"""Compare a remote flexjoint MCAP (recorded over Zenoh) with the local one, with the official
Python `mcap` reader (not our code).

For every channel, the remote file's messages must be the local file's, record by record: the
same sequence number, publish_time (= header stamp) and bytes, in the same order; with
--joined-late, the remote's may start later (a logger that joined a running stack) but must then
be the local ones from that point on, without a hole. Channels and schemas must be the same, and
so must the metadata records: every record of the local file by name, with equal maps, except
`logger_stats` (each recorder's own: only the per-channel counts of the 1 kHz topics are
compared, and only without --joined-late) and, with --joined-late, `verdict` (each file's own:
the late file's `record` finding for the samples it never had is allowed, nothing else).
With --dropped JSON ({topic: n}, the bridge's own count of messages it dropped for the network
while this remote was connected), a late joiner's record may miss up to n of the local messages of
a topic after its first one, never reorder or alter one. With --join-transient N, it may also miss
up to N more per topic that Zenoh did not deliver while the new subscription was being routed (seen
when a logger joins right after another one's link died: a hole of 2 ms next to its first
message), provided the remote file declares every hole itself (`gaps=` in its `logger_stats`).
Prints JSON {"channels": {topic: {"local": n, "remote": n, "first_remote_seq": s}}, "problems": [...]}
and exits 1 if there is any problem.
Usage: mcap_compare.py LOCAL.mcap REMOTE.mcap [--joined-late [--dropped JSON] [--join-transient N]]
"""
import json
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory

FAST = ["/joint/sensor", "/motor/command", "/controller/state", "/plant/truth"]


def load(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        channels = {}
        for ch in summary.channels.values():
            schema = summary.schemas.get(ch.schema_id)
            channels[ch.topic] = (ch.message_encoding, schema.name, schema.encoding, bytes(schema.data))
        messages = {topic: [] for topic in channels}
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            messages[channel.topic].append((message.sequence, message.publish_time, bytes(message.data)))
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[ProtobufDecoderFactory()])
        log_lines = {bytes(m.data): (d.name, d.message)
                     for _s, _c, m, d in reader.iter_decoded_messages(topics=["/log"], log_time_order=False)}
    return channels, messages, metadata, log_lines


def missing_from(local, remote):
    """How many of `local` are missing in `remote`, if `remote` is `local` with some left out (in
    order, unaltered); else None."""
    i = 0
    for m in remote:
        while i < len(local) and local[i] != m:
            i += 1
        if i == len(local):
            return None
        i += 1
    return len(local) - len(remote)


def missing_seqs(local, remote):
    """The sequence numbers of `local` that `remote` lacks."""
    have = {m[0] for m in remote}
    return [m[0] for m in local if m[0] not in have]


def declared_gaps(stats, topic):
    """The samples a file's `logger_stats` says it lost in sequence gaps on `topic`."""
    for part in stats.get(topic, "").split():
        if part.startswith("gaps="):
            return int(part[5:])
    return 0


def main(local_path, remote_path, joined_late, dropped=None, join_transient=0):
    dropped = dropped or {}
    problems = []
    lc, lm, lmeta, _ = load(local_path)
    rc, rm, rmeta, rlog = load(remote_path)
    if lc != rc:
        problems.append(f"channels or schemas differ: local {sorted(lc)} remote {sorted(rc)}")
    out = {"channels": {}, "problems": problems}
    for topic in sorted(lc):
        local, remote = lm.get(topic, []), rm.get(topic, [])
        out["channels"][topic] = {"local": len(local), "remote": len(remote),
                                  "first_remote_seq": remote[0][0] if remote else None}
        if topic == "/log":
            # The local logger records every event line; the remote has those the bridge forwarded
            # (not the bridge's own last line, sent after the end of the run): each is in the local
            # file, byte for byte. (Their numbering is each file's own.) A logger that joined late
            # adds its own account of the samples before it joined.
            local_lines = {d for (_s, _p, d) in local}
            def own(d):
                name, text = rlog[d]
                return joined_late and name == "logger" and "before the first recorded one" in text
            missing = [s for (s, _p, d) in remote if d not in local_lines and not own(d)]
            if missing:
                problems.append(f"/log: remote lines {missing[:5]} are not in the local file")
            continue
        if not joined_late:
            if local != remote:
                first = next((i for i, (a, b) in enumerate(zip(local, remote)) if a != b), min(len(local), len(remote)))
                problems.append(f"{topic}: {len(local)} local vs {len(remote)} remote messages, first difference at index {first}")
        else:
            if not remote:
                problems.append(f"{topic}: nothing recorded remotely")
                continue
            start = next((i for i, m in enumerate(local) if m == remote[0]), None)
            if start is None:
                problems.append(f"{topic}: the remote's first message (seq {remote[0][0]}) is not in the local file")
            elif local[start:] != remote:
                holes = missing_from(local[start:], remote)
                declared = declared_gaps(rmeta.get("logger_stats", {}), topic)
                allowed = dropped.get(topic, 0) + (min(join_transient, declared) if holes == declared else 0)
                out["channels"][topic].update(holes=holes, declared_gaps=declared)
                if holes is None or holes > allowed:
                    problems.append(f"{topic}: from seq {remote[0][0]} on, the remote file differs from the local one "
                                    f"({len(local) - start} local vs {len(remote)} remote messages; the bridge "
                                    f"dropped {dropped.get(topic, 0)}; the remote file declares {declared} lost in "
                                    f"gaps; missing seqs {missing_seqs(local[start:], remote)[:10]})")
    for name, local_map in lmeta.items():
        if name not in rmeta:
            problems.append(f"metadata {name!r} missing remotely")
        elif name == "logger_stats":
            if not joined_late:
                for t in FAST:
                    if local_map.get(t) != rmeta[name].get(t):
                        problems.append(f"logger_stats {t}: local {local_map.get(t)!r} remote {rmeta[name].get(t)!r}")
        elif name == "verdict" and joined_late:
            # Each file's verdict judges that file: one that joined late lacks the samples before
            # it joined (its `record` finding); every other finding must be the local one's.
            lj, rj = json.loads(local_map["json"]), json.loads(rmeta[name]["json"])
            strip = lambda j: [f for f in j["findings"] if f["rule"] != "record"]
            if strip(lj) != strip(rj) or lj["cause"] != rj["cause"]:
                problems.append(f"metadata 'verdict' differs beyond the late join's record: {lj} vs {rj}")
        elif local_map != rmeta[name]:
            keys = sorted(k for k in set(local_map) | set(rmeta[name]) if local_map.get(k) != rmeta[name].get(k))
            problems.append(f"metadata {name!r} differs in {keys}")
    out["metadata"] = sorted(rmeta)
    print(json.dumps(out, indent=1))
    return 1 if problems else 0


if __name__ == "__main__":
    argv = sys.argv[1:]
    dropped = json.loads(argv[argv.index("--dropped") + 1]) if "--dropped" in argv else {}
    if "--dropped" in argv:
        del argv[argv.index("--dropped"):argv.index("--dropped") + 2]
    transient = int(argv[argv.index("--join-transient") + 1]) if "--join-transient" in argv else 0
    if "--join-transient" in argv:
        del argv[argv.index("--join-transient"):argv.index("--join-transient") + 2]
    args = [a for a in argv if not a.startswith("--")]
    sys.exit(main(args[0], args[1], "--joined-late" in argv, dropped, transient))
