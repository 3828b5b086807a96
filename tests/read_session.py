"""An independent reader of Tandem's session files (the `mcap` package from
PyPI): prints, as JSON, the message count per topic, each channel's message
and schema encodings, the threshold changes, and the actions in the
session's `tandem.index` metadata. Every message must parse as JSON.

Usage: read_session.py FILE.mcap
"""
import json
import sys

from mcap.reader import make_reader


def main(path):
    counts, encodings, thresholds = {}, {}, []
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            encodings[channel.topic] = [channel.message_encoding, schema.encoding if schema else None]
            body = json.loads(message.data)
            if channel.topic == "/tandem/thresholds":
                thresholds.append(body)
        f.seek(0)
        index = [json.loads(m.metadata["index"]) for m in make_reader(f).iter_metadata() if m.name == "tandem.index"]
    actions = index[0].get("actions", []) if index else None
    print(json.dumps({"counts": counts, "encodings": encodings, "thresholds": thresholds, "index_actions": actions}))


if __name__ == "__main__":
    main(sys.argv[1])
