"""An independent reader of Tandem's session files (the `mcap` package from
PyPI): prints, as JSON, the message count per topic, each channel's message
and schema encodings, the threshold changes, the actions in the session's
`tandem.index` metadata, the first and last log times and the config
message's (ns), the compressions its chunks name (from its summary), and each message checked against its channel's JSON Schema
(`jsonschema`, the draft the schema names): how many were, and the first
failure per topic. Every message must parse as JSON.

Usage: read_session.py FILE.mcap
"""
import json
import sys

import jsonschema
from mcap.reader import make_reader


def main(path):
    counts, encodings, thresholds = {}, {}, []
    log_times = {"first": None, "last": None, "config": None}
    validators, validated, invalid = {}, 0, {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            encodings[channel.topic] = [channel.message_encoding, schema.encoding if schema else None]
            body = json.loads(message.data)
            if schema is not None and schema.encoding == "jsonschema":
                if schema.id not in validators:
                    document = json.loads(schema.data)
                    jsonschema.validators.validator_for(document).check_schema(document)
                    validators[schema.id] = jsonschema.validators.validator_for(document)(document)
                error = jsonschema.exceptions.best_match(validators[schema.id].iter_errors(body))
                validated += 1
                if error is not None and channel.topic not in invalid:
                    invalid[channel.topic] = f"{error.json_path}: {error.message}"
            t = message.log_time
            log_times["first"] = t if log_times["first"] is None else min(log_times["first"], t)
            log_times["last"] = t if log_times["last"] is None else max(log_times["last"], t)
            if channel.topic == "/tandem/config":
                log_times["config"] = t
            if channel.topic == "/tandem/thresholds":
                thresholds.append(body)
        f.seek(0)
        summary = make_reader(f).get_summary()
        compressions = sorted({c.compression for c in summary.chunk_indexes}) if summary else None
        f.seek(0)
        index = [json.loads(m.metadata["index"]) for m in make_reader(f).iter_metadata() if m.name == "tandem.index"]
    actions = index[0].get("actions", []) if index else None
    print(json.dumps({
        "counts": counts,
        "encodings": encodings,
        "thresholds": thresholds,
        "index_actions": actions,
        "log_times": log_times,
        "chunk_compressions": compressions,
        "validated": validated,
        "invalid": invalid,
    }))


if __name__ == "__main__":
    main(sys.argv[1])
