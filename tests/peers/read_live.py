"""What Foxglove's own client saw of `tandem serve --foxglove`
(tests/peers/foxglove_client.js's JSON lines, in FILE), decoded and checked as
tests/peers/read_session.py checks a recording: protobuf channels with the
descriptors they were advertised with, against the schema of the same name
in npm `@foxglove/schemas` (its node_modules folder is the second argument);
JSON channels against the JSON Schema they were advertised with.

Prints, as JSON: the server's capabilities, the topics advertised, per topic
the message count and rate (messages a second between the first and the last
received), the force samples `/tandem/wrench` brought (a frame's in each
message), how many messages were validated and the first failure per topic,
the first message of each topic whole, and the largest gap (ms) between a
message's log time and the wall clock at which it was received.

Usage: read_live.py FILE NODE_MODULES
"""
import base64
import json
import sys

from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory

from read_session import Checker, as_foxglove_json, foxglove_schemas


def main(path, node_modules):
    theirs = foxglove_schemas(node_modules)
    capabilities, channels, statuses = None, {}, []
    decoders, checker = {}, Checker()
    received, first, worst_lag_ms, force_samples = {}, {}, 0.0, 0
    with open(path) as f:
        lines = [json.loads(line) for line in f if line.strip()]
    for line in lines:
        if line["op"] == "serverInfo":
            capabilities = line.get("capabilities", [])
        elif line["op"] == "status":
            statuses.append(line)
        elif line["op"] == "advertise":
            for c in line["channels"]:
                channels[c["topic"]] = c
        elif line["op"] == "message":
            topic = line["topic"]
            c = channels[topic]
            data = base64.b64decode(line["data"])
            if c["encoding"] == "protobuf":
                if topic not in decoders:
                    schema = Schema(id=c["id"], name=c["schemaName"], encoding="protobuf",
                                    data=base64.b64decode(c["schema"]))
                    decoders[topic] = DecoderFactory().decoder_for("protobuf", schema)
                body = as_foxglove_json(decoders[topic](data))
                document = lambda: theirs[c["schemaName"]]
            else:
                body = json.loads(data)
                document = lambda: json.loads(c["schema"])
            checker.check(topic, document, topic, body)
            first.setdefault(topic, body)
            received.setdefault(topic, []).append(line["received_ms"])
            if topic == "/tandem/wrench":
                force_samples += len(body["samples"])
            worst_lag_ms = max(worst_lag_ms, abs(line["received_ms"] - int(line["log_time_ns"]) / 1e6))
    rates = {t: (len(r) - 1) / ((r[-1] - r[0]) / 1e3) if len(r) > 1 and r[-1] > r[0] else 0.0
             for t, r in received.items()}
    print(json.dumps({
        "capabilities": capabilities,
        "advertised": {t: [c["encoding"], c["schemaName"]] for t, c in channels.items()},
        "statuses": statuses,
        "counts": {t: len(r) for t, r in received.items()},
        "rates_hz": rates,
        "force_samples": force_samples,
        "validated": checker.validated,
        "invalid": checker.invalid,
        "first": first,
        "worst_lag_ms": worst_lag_ms,
    }))


if __name__ == "__main__":
    main(*sys.argv[1:])
