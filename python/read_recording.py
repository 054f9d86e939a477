#!/usr/bin/env python3
"""Print the messages per topic of a PVI recording (`recording.mcap`), read with the `mcap`
package from PyPI (`pip install mcap`), independently of the Rust code that wrote it.

    python3 python/read_recording.py runs/run-2026-12-21-233210/recording.mcap

Per topic: the message count, the episodes it covers and, for the per-tick topics, the ticks
per episode. A file a killed recorder left (no summary at the end) is read up to its last
complete chunk, and the script says so. Exit status 0, 1 for an unreadable file, 2 for a usage
error or a missing `mcap` package.
"""

import json
import sys
from collections import Counter, defaultdict


def main(argv):
    if len(argv) != 2:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    try:
        from mcap.exceptions import McapError
        from mcap.stream_reader import StreamReader
        from mcap.records import Channel, Message
    except ImportError:
        print("read_recording.py: needs the mcap package: pip install mcap", file=sys.stderr)
        return 2
    path = argv[1]
    counts = Counter()
    per_episode = defaultdict(Counter)
    channels = {}
    complete = True
    try:
        with open(path, "rb") as f:
            # The stream reader reads records in file order: it needs no summary, so it also
            # reads a file cut short after its last chunk.
            try:
                for record in StreamReader(f, skip_magic=False).records:
                    if isinstance(record, Channel):
                        channels[record.id] = record.topic
                    elif isinstance(record, Message):
                        topic = channels.get(record.channel_id, f"channel {record.channel_id}")
                        counts[topic] += 1
                        body = json.loads(record.data)
                        if "episode" in body and topic != "/pvi/model":
                            per_episode[topic][body["episode"]] += 1
            except (McapError, EOFError, ValueError) as e:
                complete = False
                print(f"(the file ends early: {e}; read up to its last complete record)")
    except OSError as e:
        print(f"read_recording.py: {path}: {e}", file=sys.stderr)
        return 1
    for topic in sorted(counts):
        episodes = per_episode.get(topic)
        detail = ""
        if episodes:
            detail = "  per episode: " + ", ".join(
                f"{e}: {n}" for e, n in sorted(episodes.items())
            )
        print(f"{topic:16} {counts[topic]:7}{detail}")
    if complete and not counts:
        print("(no messages)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
