"""The study report's oracle (tests/sessions: a study's report). Recomputes
every trial's Table I figures from the study folder's recordings with its
own reader (the `mcap` package, numpy, its own UR5e kinematics), reads the
report's CSV tables with pandas and its JSON, and checks:

- every trial's figures in trials.csv against the recomputed ones (1e-9);
- the excluded trial: not valid, its reason, and out of every figure;
- on the report's figures, so checked: Table I's means and SDs, and each
  paired comparison against scipy (ttest_rel; wilcoxon with zeros dropped,
  no continuity correction, the method the report names) on the
  per-participant means, and its mixed model against R's lme4 and lmerTest
  (tests/peers/lmm_oracle.R), each to 1e-6;
- the questionnaires, from the plan's item bank and answers.jsonl read
  here: every row of answers.csv (the newest entry, its score reversed
  for a reverse-coded item, its edits), Table III's means and SEs over
  participants, each construct's comparisons as above, and each
  presurvey pair's Wilcoxon test.

- the Parquet tables (pyarrow, through pandas): every cell equal to the
  CSV's, a missing value a null, a datetime the same instant.

Usage: study_report_check.py STUDY_DIR CSV_DIR REPORT_JSON LMM_ORACLE_R PARQUET_DIR.
Prints JSON: {"trials": n, "checked": n, "answers": n, "answer_checks": n,
"failures": [...]}."""

import glob
import json
import math
import os
import subprocess
import sys
import tempfile
import tomllib

import numpy as np
import pandas as pd
from mcap.reader import make_reader
from scipy import stats

study_dir, csv_dir, report_json, lmm_oracle, parquet_dir = sys.argv[1:6]
failures = []
checked = 0

# UR5e, standard DH (Universal Robots' published parameters).
D = [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996]
A = [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0]
ALPHA = [math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0]


def tool_point(q, tcp_offset):
    t = np.eye(4)
    for i in range(6):
        c, s = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(ALPHA[i]), math.sin(ALPHA[i])
        t = t @ np.array([[c, -s * ca, s * sa, A[i] * c],
                          [s, c * ca, -c * sa, A[i] * s],
                          [0.0, sa, ca, D[i]],
                          [0.0, 0.0, 0.0, 1.0]])
    return (t @ np.array([0.0, 0.0, tcp_offset, 1.0]))[:3]


MODE_AFTER = {"cooperation_detected": "approach", "contact": "guidance",
              "abnormal_detected": "coexistence", "release": "coexistence"}


def hand_on_tool(system, mode):
    if system == "cooperation":
        return True
    if system == "coexistence":
        return False
    return mode == "guidance"


def path(points):
    points = np.asarray(points, dtype=float)
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum()) if len(points) > 1 else 0.0


def leaves(spec):
    """A tree's leaves in its storage order: breadth first."""
    order, level = [], [spec]
    while level:
        order.extend(n for n in level if not n.get("children"))
        level = [c for n in level for c in n.get("children", [])]
    return [n["name"] for n in order]


def score(frame, trees, tally):
    """One state frame's frame-wise scores, as docs/protocol.md's `truth.labels` are meant."""
    labels, posteriors = frame["truth"]["labels"], frame["posteriors"]
    best, best_p = None, None
    for leaf in leaves(trees[frame["tree"]]):
        p = posteriors.get(leaf, 0.0)
        if best_p is None or p >= best_p:  # the last of equals
            best, best_p = leaf, p
    tally["task"].append(best == labels["task"])
    tally["task_reach"].append(best == labels["reach"])

    def above(a, b):
        return posteriors[a] > posteriors[b] if a in posteriors and b in posteriors else None

    if frame["mode"] == "guidance":
        cooperation = True
    elif frame["tree"] == "it":
        cooperation = above("cooperation", "coexistence")
    else:
        cooperation = above("normal", "abnormal")
    if cooperation is not None:
        tally["interaction"].append(cooperation == labels["cooperation"])
    if frame["tree"] == "vt" and frame["mode"] == "approach":
        normal = above("normal", "abnormal")
        if normal is not None:
            tally["verification"].append(normal == labels["cooperation"])


def ratio(xs, has):
    return sum(xs) / len(xs) if has and xs else None


def measure(trial, tcp_offset):
    completion = trial["end_s"] - trial["start_s"]
    times = np.array([s for s, _ in trial["joints"]])
    points = np.array([tool_point(q, tcp_offset) for _, q in trial["joints"]])
    # The tool's speed over each interval between joint samples; a force
    # sample takes the interval that ends at or after it.
    chord = np.zeros(len(times))
    chord[1:] = np.linalg.norm(np.diff(points, axis=0), axis=1) / np.diff(times)
    forces = sorted(trial["forces"], key=lambda f: f[0])
    s = np.array([f[0] for f in forces])
    sample_t = np.array([f[1] for f in forces])
    force = np.abs(np.array([f[2] for f in forces]))
    after = np.minimum(np.searchsorted(times, s, side="left"), len(times) - 1)
    speed = np.where(after == 0, 0.0, chord[after])
    dt = np.concatenate([[0.0], np.diff(sample_t)])
    events = sorted(trial["events"], key=lambda e: e[0])
    modes, mode = [], "coexistence"
    for _, kind in events:
        mode = MODE_AFTER.get(kind, mode)
        modes.append(mode)
    seen = np.searchsorted(np.array([e[0] for e in events]), s, side="right")
    on_tool = np.array([hand_on_tool(trial["system"], modes[k - 1] if k > 0 else "coexistence") for k in seen])
    impulse = float(np.sum(np.where(on_tool, force * dt, 0.0)))
    energy = float(np.sum(np.where(on_tool, force * speed * dt, 0.0)))
    asking = sorted(trial["asking"])
    ask_times = [s for s, _ in asking]

    def asked(s):
        if not asking:
            return True
        i = min(np.searchsorted(ask_times, s, side="left"), len(asking) - 1)
        return asking[i][1]

    recoveries = abnormal = detected = 0
    guided, mode = False, "coexistence"
    for s, kind in events:
        if kind == "abnormal_detected":
            detected += 1
            abnormal += not asked(s)
        elif kind == "contact":
            guided = asked(s)
            abnormal += not guided
        elif kind == "release":
            recoveries += guided
            guided = False
        mode = MODE_AFTER.get(kind, mode)
    abnormal += bool(asking) and mode == "approach" and not asking[-1][1]
    hit = trial["system"] in ("hit-it", "hit-itvt")
    tally, scored = trial["tally"], trial["scored"]
    tracks = trial["system"] != "cooperation"
    return {
        "task_accuracy": ratio(tally["task"], scored and tracks),
        "task_accuracy_reach": ratio(tally["task_reach"], scored and tracks),
        "interaction_accuracy": ratio(tally["interaction"], scored and hit),
        "verification_accuracy": ratio(tally["verification"], scored and trial["system"] == "hit-itvt"),
        "completion_s": completion,
        "robot_path_m": path(points),
        "human_path_m": path(trial["wrist"]),
        "human_force_n": impulse / max(completion, 0.002),
        "human_energy_j": energy,
        "failures_count": trial["failures"],
        "failure_recoveries_count": recoveries if hit else None,
        "abnormal_count": abnormal if hit else None,
        "abnormal_detected_count": detected if trial["system"] == "hit-itvt" else None,
    }


# Every trial of every session, in the order written. A session goes on
# in parts (`tandem serve --study` starts one after each trial's end): a
# part's config names its session, its number and the session clock's
# zero, and a trial may end in a later part than it began.
def config_of(path):
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if channel.topic == "/tandem/config":
                return json.loads(message.data), message.log_time
    raise ValueError(f"{path} has no config")


sessions = {}
for file in sorted(glob.glob(os.path.join(study_dir, "*.mcap"))):
    config, log_time = config_of(file)
    part = config.get("part") or {}
    session = part.get("session", os.path.basename(file)[: -len(".mcap")])
    sessions.setdefault(session, []).append((part.get("number", 1), part.get("origin_unix_ns", log_time), file))

trials = []
for session, parts in sorted(sessions.items()):
    parts.sort()
    origin, tcp_offset, open_trial = parts[0][1], None, None
    for _, _, file in parts:
        with open(file, "rb") as f:
            for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
                topic, data = channel.topic, json.loads(message.data) if channel.message_encoding == "json" else None
                s = (message.log_time - origin) / 1e9
                if topic == "/tandem/config":
                    tcp_offset = data["workcell"]["robot"]["motion"]["tcp_offset_m"]
                    trees = data["trees"]
                elif topic == "/tandem/trials":
                    if data["mark"] == "start":
                        open_trial = {"start_s": s, "system": data["system"],
                                      "participant": data["study"]["participant"],
                                      "joints": [], "wrist": [], "forces": [], "events": [], "asking": [],
                                      "failures": 0, "origin": origin, "tcp": tcp_offset,
                                      "tally": {"task": [], "task_reach": [], "interaction": [], "verification": []},
                                      "scored": False}
                        trials.append(open_trial)
                    elif data["mark"] == "failure" and open_trial:
                        open_trial["failures"] += 1
                    elif data["mark"] == "end" and open_trial:
                        open_trial.update(end_s=s, outcome=data["outcome"], reason=data.get("reason"))
                        open_trial = None
                elif open_trial is None:
                    continue
                elif topic == "/tandem/joint_states":
                    open_trial["joints"].append((s, data["position"]))
                elif topic == "/tandem/wrist":
                    open_trial["wrist"].append(data["position"])
                elif topic == "/tandem/wrench":
                    first = data["samples"][0]["t"]
                    open_trial["forces"].extend((s + (x["t"] - first), x["t"], x["force_n"]) for x in data["samples"])
                elif topic == "/tandem/events":
                    open_trial["events"].append((s, data["event"]))
                elif topic == "/tandem/state" and data.get("truth"):
                    open_trial["asking"].append((s, data["truth"]["cooperation"]))
                    truth = data["truth"]
                    if (truth.get("labels") and data.get("trial_open") and not truth.get("finished")
                            and data["posteriors"]):
                        score(data, trees, open_trial["tally"])
                        open_trial["scored"] = True
ended = sorted((t for t in trials if "end_s" in t), key=lambda t: t["origin"] / 1e9 + t["end_s"])
for t in ended:
    t["metrics"] = measure(t, t["tcp"])

table = pd.read_csv(os.path.join(csv_dir, "trials.csv"), na_values=["NA"], keep_default_na=False)
report = json.load(open(report_json))
if len(table) != len(ended):
    failures.append(f"{len(table)} rows in trials.csv, {len(ended)} trials recorded")


def close(what, ours, oracle, tolerance):
    global checked
    checked += 1
    both_missing = (ours is None or (isinstance(ours, float) and math.isnan(ours))) and oracle is None
    if both_missing:
        return
    if oracle is None or ours is None or abs(ours - oracle) > tolerance * max(1.0, abs(oracle)):
        failures.append(f"{what}: the report's {ours!r}, the oracle's {oracle!r}")


for (_, row), t in zip(table.iterrows(), ended):
    key = f"{row['participant']} {row['system']} trial {row['trial_in_study']}"
    if (row["participant"], row["system"]) != (t["participant"], t["system"]):
        failures.append(f"{key}: the recording's trial is {t['participant']} {t['system']}")
        continue
    for column, value in t["metrics"].items():
        close(f"{key} {column}", None if pd.isna(row[column]) else float(row[column]), value, 1e-9)
    invalid = t["outcome"] == "invalid"
    if bool(row["valid"]) == invalid:
        failures.append(f"{key}: valid is {row['valid']}, the trial ended {t['outcome']}")
    if invalid and row["invalid_reason"] != t["reason"]:
        failures.append(f"{key}: reason {row['invalid_reason']!r}, recorded {t['reason']!r}")

    # The statistics below are checked on the report's own figures (equal
    # to the recomputed ones, as checked here): a Wilcoxon test drops zero
    # differences, and two figures equal to 1e-9 are not always both zero.
    t["metrics"] = {c: (None if pd.isna(row[c]) else float(row[c])) for c in t["metrics"]}

valid = [t for t in ended if t["outcome"] == "completed"]
excluded = [e["reason"] for e in report["exclusions"]]
if sorted(excluded) != sorted(t["reason"] for t in ended if t["outcome"] == "invalid"):
    failures.append(f"exclusions {excluded}")
metrics = ["completion_s", "robot_path_m", "human_path_m", "human_force_n", "human_energy_j",
           "failures_count", "failure_recoveries_count", "abnormal_count"]
for column in report["table_i"]:
    system = column["system"]
    mine = [t for t in valid if t["system"] == system]
    if column["n"] != len(mine):
        failures.append(f"Table I {system}: n {column['n']}, {len(mine)} valid trials")
    for metric in metrics:
        values = [t["metrics"][metric] for t in mine if t["metrics"][metric] is not None]
        got = column["metrics"].get(metric)
        if not values:
            if got is not None:
                failures.append(f"Table I {system} {metric}: {got}, no values")
            continue
        close(f"Table I {system} {metric} mean", got and got["mean"], float(np.mean(values)), 1e-9)
        sd = float(np.std(values, ddof=1)) if len(values) > 1 else 0.0
        close(f"Table I {system} {metric} sd", got and got["sd"], sd, 1e-9)


def participant_means(observed, a, b):
    """Each participant's mean under a and under b, for those with both."""
    sums = {}
    for participant, system, v in observed:
        if system in (a, b):
            sums.setdefault(participant, {}).setdefault(system, []).append(v)
    pairs = [(np.mean(s[a]), np.mean(s[b])) for _, s in sorted(sums.items()) if a in s and b in s]
    return [p[0] for p in pairs], [p[1] for p in pairs]


systems = report["systems"]
scratch = tempfile.mkdtemp()


def fit_oracles(measures):
    """R's fits of every measure observed under three systems: {measure: (present, {name: value} or None)}."""
    files, fits = {}, {}
    for measure, observed in measures.items():
        present = [s for s in systems if any(o[1] == s for o in observed)]
        if len(present) != 3:
            continue
        name = os.path.join(scratch, f"{len(files)}.csv")
        with open(name, "w") as data:
            data.write("participant,system,y\n")
            for s in present:
                for participant, system, v in observed:
                    if system == s:
                        data.write(f"{participant},{s},{v!r}\n")
        files[name] = (measure, present)
    if not files:
        return fits
    run = subprocess.run(["Rscript", lmm_oracle, *files], capture_output=True, text=True)
    if run.returncode != 0:
        failures.append(f"the R oracle failed: {run.stderr}")
    current = None
    for line in run.stdout.splitlines():
        words = line.split(maxsplit=1)
        if words and words[0] == "file":
            measure, present = files[words[1].strip()]
            current = fits[measure] = (present, {})
        elif words and words[0] == "error" and current is not None:
            fits[measure] = (current[0], None)
        elif len(words) == 2 and current is not None and current[1] is not None:
            current[1][words[0]] = float(words[1])
    return fits


def check_wilcoxon(what, tested, a, b):
    d = np.array(a) - np.array(b)
    if "not_computed" in tested:
        if np.count_nonzero(d) > 0:
            failures.append(f"{what}: Wilcoxon not computed ({tested['not_computed']})")
        return
    method = {"exact": "exact", "normal": "asymptotic"}[tested["method"]]
    w = stats.wilcoxon(a, b, zero_method="wilcox", correction=False, method=method)
    close(f"{what} W", tested["statistic"], float(w.statistic), 1e-6)
    close(f"{what} W p", tested["p"], float(w.pvalue), 1e-6)


def check_comparisons(comparisons, measures):
    """Each comparison's paired t and Wilcoxon against scipy, its mixed model against lmerTest."""
    lmm = fit_oracles(measures)
    for c in comparisons:
        what = f"{c['metric']} {c['a']} - {c['b']}"
        a, b = participant_means(measures[c["metric"]], c["a"], c["b"])
        if c["participants"] != len(a):
            failures.append(f"{what}: {c['participants']} participants, {len(a)} with both")
        d = np.array(a) - np.array(b)
        if "not_computed" in c["paired_t"]:
            if len(d) >= 2 and np.std(d) > 0:
                failures.append(f"{what}: t not computed ({c['paired_t']['not_computed']})")
        else:
            t = stats.ttest_rel(a, b)
            close(f"{what} t", c["paired_t"]["t"], float(t.statistic), 1e-6)
            close(f"{what} t df", c["paired_t"]["df"], float(t.df), 1e-6)
            close(f"{what} t p", c["paired_t"]["p"], float(t.pvalue), 1e-6)
        check_wilcoxon(what, c["wilcoxon"], a, b)
        present, oracle = lmm.get(c["metric"], (None, None))
        if present is None:
            continue
        m = c["mixed_model"]
        if oracle is None:
            if "not_computed" not in m:
                failures.append(f"{what}: R could not fit the model, the report did")
            continue
        if "not_computed" in m:
            failures.append(f"{what}: the mixed model was not computed ({m['not_computed']})")
            continue
        i, j = present.index(c["a"]), present.index(c["b"])
        if i == 0:
            keys, sign = [f"coef{j}_{x}" for x in ("estimate", "se", "df", "t", "p")], -1.0
        else:
            keys, sign = [f"contrast_{x}" for x in ("estimate", "se", "df", "t", "p")], 1.0
            if (i, j) != (1, 2):
                failures.append(f"{what}: no oracle for this pair")
                continue
        for name, key, s in zip(("estimate", "se", "df", "t", "p"), keys, (sign, 1, 1, sign, 1)):
            close(f"{what} mixed {name}", m[name], s * oracle[key], 1e-6)
        if bool(m["singular"]) != bool(oracle["singular"]):
            failures.append(f"{what}: singular {m['singular']}, R's {oracle['singular']}")


check_comparisons(report["comparisons"], {
    metric: [(t["participant"], t["system"], t["metrics"][metric]) for t in valid if t["metrics"][metric] is not None]
    for metric in metrics})
trial_checks = checked

# The questionnaires: the plan's item bank (tomllib) and answers.jsonl,
# read here; the newest entry of an item is its answer.
with open(os.path.join(study_dir, "study.toml"), "rb") as f:
    plan = tomllib.load(f)
items = {(q["id"], i["id"]): (q, i) for q in plan.get("questionnaire", []) for i in q["item"]}
newest, edits = {}, {}
with open(os.path.join(study_dir, "answers.jsonl")) as f:
    for line in f:
        e = json.loads(line)
        key = (e["participant"], e["questionnaire"], e.get("system"), e["item"])
        edits[key] = edits.get(key, -1) + 1
        newest[key] = e
answers = pd.read_csv(os.path.join(csv_dir, "answers.csv"), na_values=["NA"], keep_default_na=False)
if len(answers) != len(newest):
    failures.append(f"{len(answers)} rows in answers.csv, {len(newest)} items answered")
scored = {}
for _, row in answers.iterrows():
    system = None if pd.isna(row["system"]) else row["system"]
    key = (row["participant"], row["questionnaire"], system, row["item"])
    e = newest.get(key)
    if e is None:
        failures.append(f"answers.csv {key}: no such answer")
        continue
    q, item = items[(key[1], key[3])]
    score = item["min"] + item["max"] - e["value"] if item.get("reverse", False) else e["value"]
    close(f"{key} value", float(row["value"]), float(e["value"]), 0)
    close(f"{key} score", float(row["score"]), float(score), 0)
    close(f"{key} edits", float(row["edits"]), float(edits[key]), 0)
    if (row["construct"], bool(row["reverse_coded"]), int(row["scale_min"]), int(row["scale_max"])) != \
            (item["construct"], item.get("reverse", False), item["min"], item["max"]):
        failures.append(f"{key}: item columns {row['construct']} {row['reverse_coded']}")
    if row["entered_by"] != e["by"]:
        failures.append(f"{key}: entered_by {row['entered_by']!r}, the file's {e['by']!r}")
    construct_key = (key[1], item["construct"], key[0], system)
    scored.setdefault(construct_key, []).append(score)
scores = {k: float(np.mean(v)) for k, v in scored.items()}

for table in report["table_iii"]:
    qid = table["questionnaire"]
    for column in table["columns"]:
        for construct in table["constructs"]:
            values = [v for (q, c, p, s), v in scores.items() if q == qid and c == construct and s == column["system"]]
            got = column["constructs"].get(construct)
            if not values:
                if got is not None:
                    failures.append(f"Table III {qid} {column['system']} {construct}: {got}, no answers")
                continue
            what = f"Table III {qid} {column['system']} {construct}"
            close(f"{what} mean", got and got["mean"], float(np.mean(values)), 1e-9)
            se = float(np.std(values, ddof=1) / math.sqrt(len(values))) if len(values) > 1 else 0.0
            close(f"{what} se", got and got["se"], se, 1e-9)
    check_comparisons(table["comparisons"], {
        construct: [(p, s, v) for (q, c, p, s), v in scores.items() if q == qid and c == construct]
        for construct in table["constructs"]})
for table in report["presurveys"]:
    qid = table["questionnaire"]
    for t in table["tests"]:
        of = {c: {p: v for (q, cc, p, s), v in scores.items() if q == qid and cc == c} for c in (t["a"], t["b"])}
        both = sorted(set(of[t["a"]]) & set(of[t["b"]]))
        if t["participants"] != len(both):
            failures.append(f"presurvey {t['a']} - {t['b']}: {t['participants']} participants, {len(both)}")
        check_wilcoxon(f"presurvey {t['a']} - {t['b']}", t["wilcoxon"],
                       [of[t["a"]][p] for p in both], [of[t["b"]][p] for p in both])

answer_checks = checked - trial_checks

# The Parquet tables: the same cells as the CSV's.
with open(os.path.join(csv_dir, "datapackage.json")) as f:
    package = json.load(f)
parquet_tables = 0
for resource in package["resources"]:
    name = resource["name"]
    from_csv = pd.read_csv(os.path.join(csv_dir, f"{name}.csv"), na_values=["NA"], keep_default_na=False)
    from_parquet = pd.read_parquet(os.path.join(parquet_dir, f"{name}.parquet"))
    if list(from_parquet.columns) != list(from_csv.columns) or len(from_parquet) != len(from_csv):
        failures.append(f"{name}.parquet: columns or rows differ from {name}.csv")
        continue
    for field in resource["schema"]["fields"]:
        column = field["name"]
        a, b = from_csv[column], from_parquet[column]
        if field["type"] == "datetime":
            a = pd.to_datetime(a, utc=True)
        for i, (x, y) in enumerate(zip(a, b)):
            if pd.isna(x) and pd.isna(y):
                continue
            if pd.isna(x) or pd.isna(y) or x != y:
                failures.append(f"{name} row {i} {column}: CSV {x!r}, Parquet {y!r}")
    parquet_tables += 1

json.dump({"trials": len(ended), "valid": len(valid), "checked": trial_checks, "answers": len(answers),
           "answer_checks": answer_checks, "parquet_tables": parquet_tables, "failures": failures}, sys.stdout)
