"""An independent reader of Tandem's session files (the `mcap` package from
PyPI): prints, as JSON, the message count per topic, each channel's message
and schema encodings, the threshold changes, the trial marks, the config's
system and the systems of the state frames in order (each change once),
the actions, notes, trials and study in the session's `tandem.index` metadata, its other metadata records by
name (`session`, `study`), the first and last log times and the config
message's (ns), the compressions its chunks name (from its summary), and
each message checked against its channel's JSON Schema (`jsonschema`, the
draft the schema names): how many were, and the first failure per topic.
Every JSON message must parse.

The Foxglove channels (protobuf, schemas named `foxglove.*`) are decoded
with the descriptors the file carries (`mcap-protobuf-support`), turned
into the JSON form Foxglove's JSON Schemas describe (times as `sec` and
`nsec`, enums as numbers, every field present), and checked against the
schema of the same name in Foxglove's npm package `@foxglove/schemas`,
whose `node_modules` folder is the second argument (without it they are
only counted). The first message of each is printed whole (`first`).

The flow's call log (`/tandem/flow_inputs`, protobuf `tandem.FlowInputs`,
calls by column) is decoded with its descriptor from the file and checked
for what its schema cannot say: every call of a known kind, every column
as long as its calls need. `flow_calls` counts the calls by kind, and
`wrench_samples` the force samples of `/tandem/wrench` (a frame's in a
message; older sessions: one a message).

Usage: read_session.py FILE.mcap [NODE_MODULES]
"""
import base64
import json
import subprocess
import sys

import jsonschema
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def foxglove_schemas(node_modules):
    """Every JSON Schema of @foxglove/schemas, by its title (foxglove.Log, ...)."""
    script = ("const s = require('@foxglove/schemas/jsonschema');"
              "console.log(JSON.stringify(Object.fromEntries(Object.values(s).map(v => [v.title, v]))))")
    out = subprocess.run(["node", "-e", script], env={"NODE_PATH": node_modules, "PATH": "/usr/bin:/bin"},
                         check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


def as_foxglove_json(message):
    """A protobuf message in the JSON form of Foxglove's JSON Schemas."""
    def value(field, v):
        if field.message_type is not None:
            if field.message_type.full_name in ("google.protobuf.Timestamp", "google.protobuf.Duration"):
                return {"sec": v.seconds, "nsec": v.nanos}
            return as_foxglove_json(v)
        if field.type == field.TYPE_BYTES:
            return base64.b64encode(v).decode()
        return v
    out = {}
    for field in message.DESCRIPTOR.fields:
        v = getattr(message, field.name)
        repeated = field.is_repeated
        out[field.name] = [value(field, x) for x in v] if repeated else value(field, v)
    return out


# The kinds of call in a tandem.FlowInputs message's `calls` bytes, and the
# columns each call takes entries from (name, entries per call).
CALLS = {
    1: ("start", [("start_config_json", 1)]),
    2: ("force", [("force_t_s", 1), ("force_n", 1)]),
    3: ("track", [("track_t_s", 1), ("wrist_m", 3)]),
    4: ("track_with_end_effector", [("track_t_s", 1), ("wrist_m", 3), ("end_effector_m", 3)]),
    5: ("pop_task", [("pop_task_t_s", 1)]),
    6: ("thresholds", [("thresholds_t_s", 1), ("thresholds_json", 1)]),
}


def check_calls(batch, flow_calls):
    """Counts a tandem.FlowInputs batch's calls; what is wrong with it, or None."""
    needed = {}
    for byte in batch.calls:
        if byte not in CALLS:
            return f"a call of unknown kind {byte}"
        name, columns = CALLS[byte]
        flow_calls[name] = flow_calls.get(name, 0) + 1
        for column, n in columns:
            needed[column] = needed.get(column, 0) + n
    for field in batch.DESCRIPTOR.fields:
        if field.is_repeated and len(getattr(batch, field.name)) != needed.get(field.name, 0):
            return f"{field.name} holds {len(getattr(batch, field.name))} entries for {needed.get(field.name, 0)}"
    for text in list(batch.start_config_json) + list(batch.thresholds_json):
        json.loads(text)
    return None


def validator(document):
    jsonschema.validators.validator_for(document).check_schema(document)
    return jsonschema.validators.validator_for(document)(document)


class Checker:
    """Messages checked against their schemas: a validator per key (made
    once, from `document()`), how many were checked, and the first failure
    per topic."""

    def __init__(self):
        self.validators, self.validated, self.invalid = {}, 0, {}

    def check(self, key, document, topic, body):
        if key not in self.validators:
            self.validators[key] = validator(document())
        error = jsonschema.exceptions.best_match(self.validators[key].iter_errors(body))
        self.note(topic, None if error is None else f"{error.json_path}: {error.message}")

    def note(self, topic, problem):
        """A message checked some other way: what was wrong with it, or None."""
        self.validated += 1
        if problem is not None and topic not in self.invalid:
            self.invalid[topic] = problem


def main(path, node_modules=None):
    counts, encodings, thresholds, trials, systems = {}, {}, [], [], []
    config = None
    log_times = {"first": None, "last": None, "config": None}
    checker, decoders, flow_calls = Checker(), {}, {}
    theirs = foxglove_schemas(node_modules) if node_modules else None
    first, wrench_samples = {}, 0
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            encodings[channel.topic] = [channel.message_encoding, schema.encoding if schema else None]
            body, document = None, None
            if channel.message_encoding == "json":
                body = json.loads(message.data)
                if schema is not None and schema.encoding == "jsonschema":
                    document = lambda: json.loads(schema.data)
            elif channel.message_encoding == "protobuf" and schema.name == "tandem.FlowInputs":
                if schema.id not in decoders:
                    decoders[schema.id] = DecoderFactory().decoder_for("protobuf", schema)
                checker.note(channel.topic, check_calls(decoders[schema.id](message.data), flow_calls))
            elif channel.message_encoding == "protobuf" and theirs is not None:
                if schema.id not in decoders:
                    decoders[schema.id] = DecoderFactory().decoder_for("protobuf", schema)
                body = as_foxglove_json(decoders[schema.id](message.data))
                document = lambda: theirs[schema.name]
                first.setdefault(channel.topic, body)
            if document is not None:
                checker.check(schema.id, document, channel.topic, body)
            t = message.log_time
            log_times["first"] = t if log_times["first"] is None else min(log_times["first"], t)
            log_times["last"] = t if log_times["last"] is None else max(log_times["last"], t)
            if channel.topic == "/tandem/config":
                log_times["config"], config = t, body
            if channel.topic == "/tandem/thresholds":
                thresholds.append(body)
            if channel.topic == "/tandem/trials":
                trials.append(body)
            if channel.topic == "/tandem/state" and (not systems or systems[-1] != body.get("system")):
                systems.append(body.get("system"))
            if channel.topic == "/tandem/wrench":
                wrench_samples += len(body["samples"]) if "samples" in body else 1
        f.seek(0)
        summary = make_reader(f).get_summary()
        compressions = sorted({c.compression for c in summary.chunk_indexes}) if summary else None
        f.seek(0)
        metadata = list(make_reader(f).iter_metadata())
        index = [json.loads(m.metadata["index"]) for m in metadata if m.name == "tandem.index"]
        other_metadata = {m.name: dict(m.metadata) for m in metadata if m.name != "tandem.index"}
    actions = index[0].get("actions", []) if index else None
    notes = index[0].get("notes", []) if index else None
    print(json.dumps({
        "counts": counts,
        "encodings": encodings,
        "thresholds": thresholds,
        "index_actions": actions,
        "index_notes": notes,
        "index_study": index[0].get("study") if index else None,
        "index_trials": index[0].get("trials", []) if index else None,
        "trials": trials,
        "config_system": config.get("system") if config else None,
        "frame_systems": systems,
        "metadata": other_metadata,
        "log_times": log_times,
        "chunk_compressions": compressions,
        "validated": checker.validated,
        "invalid": checker.invalid,
        "first": first,
        "flow_calls": flow_calls,
        "wrench_samples": wrench_samples,
    }))


if __name__ == "__main__":
    main(*sys.argv[1:])
