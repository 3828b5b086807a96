//! The report's tables for R and pandas: long format, one row per trial
//! (`trials`), per participant (`participants`) and per item answered
//! (`answers`), as CSV with an explicit `NA` for a missing value, or as
//! Parquet with nulls, with a Frictionless Data Package
//! (`datapackage.json`) that describes every field: its type, its unit and
//! what it means.
//!
//! Each table's columns are declared once ([`Column`]): the CSV and
//! Parquet writers and the data package are all read from that list, so
//! that the dictionary cannot drift from the data.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde_json::json;

use tandem_shared::study::questionnaire::When;

use super::report::{AnswerRow, METRICS, ParticipantRow, Report, TrialRow};

/// The missing value, in every table.
pub const NA: &str = "NA";

/// A field's Frictionless type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FieldType {
    Text,
    Integer,
    Number,
    Boolean,
    Datetime,
}

impl FieldType {
    fn as_str(self) -> &'static str {
        match self {
            FieldType::Text => "string",
            FieldType::Integer => "integer",
            FieldType::Number => "number",
            FieldType::Boolean => "boolean",
            FieldType::Datetime => "datetime",
        }
    }
}

/// A column's value in a row (`None`: missing).
pub type Cell<R> = Box<dyn Fn(&R) -> Option<String>>;

/// One column of a table: its name (with its unit), type, description,
/// and its value in a row (`None`: missing).
pub struct Column<R> {
    pub name: String,
    pub kind: FieldType,
    pub description: String,
    pub value: Cell<R>,
}

fn column<R>(
    name: &str,
    kind: FieldType,
    description: &str,
    value: impl Fn(&R) -> Option<String> + 'static,
) -> Column<R> {
    Column { name: name.to_owned(), kind, description: description.to_owned(), value: Box::new(value) }
}

/// The `trials` table's columns.
pub fn trial_columns() -> Vec<Column<TrialRow>> {
    use FieldType::{Boolean, Datetime, Integer, Number, Text};
    let mut columns = vec![
        column("study", Text, "The study's id.", |r: &TrialRow| Some(r.study.clone())),
        column("participant", Text, "The participant's code.", |r: &TrialRow| Some(r.participant.clone())),
        column("system", Text, "The system in force: coexistence, cooperation, hit-it or hit-itvt.", |r: &TrialRow| {
            Some(r.system.as_str().to_owned())
        }),
        column("sequence", Integer, "The participant's sequence of systems in the plan, from 1.", |r: &TrialRow| {
            r.sequence.map(|v| v.to_string())
        }),
        column(
            "period",
            Integer,
            "The block's period: the system's place in the participant's order, from 1.",
            |r: &TrialRow| r.period.map(|v| v.to_string()),
        ),
        column(
            "trial_in_system",
            Integer,
            "The trial's number within the participant's block of its system.",
            |r: &TrialRow| Some(r.trial_in_system.to_string()),
        ),
        column("trial_in_study", Integer, "The trial's number within the participant's trials.", |r: &TrialRow| {
            Some(r.trial_in_study.to_string())
        }),
        column("session", Text, "The id of the session that recorded it.", |r: &TrialRow| Some(r.session.clone())),
        column(
            "file_sha256",
            Text,
            "The SHA-256 of the session's files, part by part, space-separated.",
            |r: &TrialRow| Some(r.file_sha256.join(" ")),
        ),
        column("start_utc", Datetime, "The trial's start mark (ISO 8601, UTC).", |r: &TrialRow| {
            Some(r.start_utc.clone())
        }),
        column("end_utc", Datetime, "The trial's end mark (ISO 8601, UTC).", |r: &TrialRow| Some(r.end_utc.clone())),
        column(
            "valid",
            Boolean,
            "Whether the trial counts: false if marked invalid, or if its participant is not in the plan.",
            |r: &TrialRow| Some(r.valid.to_string()),
        ),
        column("invalid_reason", Text, "Why the trial does not count.", |r: &TrialRow| r.invalid_reason.clone()),
    ];
    for metric in METRICS {
        let of = metric.of;
        let kind = if metric.column.ends_with("_count") { Integer } else { Number };
        columns
            .push(column(metric.column, kind, metric.label, move |r: &TrialRow| of(&r.metrics).map(|v| v.to_string())));
    }
    columns.extend([
        column("abnormal_detected_count", Integer, "abnormal_detected events # (HIT-ITVT)", |r: &TrialRow| {
            r.metrics.abnormal_detected.map(|v| v.to_string())
        }),
        column("task_accuracy", Number, "Frame-wise task accuracy, Fig. 8's labels (simulation)", |r: &TrialRow| {
            r.metrics.task_accuracy.map(|v| v.to_string())
        }),
        column("task_accuracy_reach", Number, "Frame-wise task accuracy by reach (simulation)", |r: &TrialRow| {
            r.metrics.task_accuracy_reach.map(|v| v.to_string())
        }),
        column("interaction_accuracy", Number, "Frame-wise interaction accuracy (simulation, HIT)", |r: &TrialRow| {
            r.metrics.interaction_accuracy.map(|v| v.to_string())
        }),
        column(
            "verification_accuracy",
            Number,
            "Frame-wise verification accuracy (simulation, HIT-ITVT)",
            |r: &TrialRow| r.metrics.verification_accuracy.map(|v| v.to_string()),
        ),
        column(
            "counts_from_truth",
            Boolean,
            "Whether the recovery and abnormal counts knew what the human wanted (simulation).",
            |r: &TrialRow| Some(r.metrics.truth.to_string()),
        ),
        column(
            "table_ii",
            Boolean,
            "In Table II's subset: a HIT system's valid trial with an abnormal event.",
            |r: &TrialRow| Some(r.table_ii.to_string()),
        ),
        column("tandem_version", Text, "The Tandem version that made the report.", |_: &TrialRow| {
            Some(env!("CARGO_PKG_VERSION").to_owned())
        }),
    ]);
    columns
}

/// The `participants` table's columns.
pub fn participant_columns() -> Vec<Column<ParticipantRow>> {
    use FieldType::{Integer, Text};
    vec![
        column("participant", Text, "The participant's code.", |r: &ParticipantRow| Some(r.participant.clone())),
        column(
            "sequence",
            Integer,
            "The participant's sequence of systems in the plan, from 1.",
            |r: &ParticipantRow| r.sequence.map(|v| v.to_string()),
        ),
        column(
            "order",
            Text,
            "The participant's systems in the plan's order, space-separated.",
            |r: &ParticipantRow| Some(r.order.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(" ")),
        ),
        column("valid_trials", Integer, "Trials that count.", |r: &ParticipantRow| Some(r.valid_trials.to_string())),
        column("invalid_trials", Integer, "Trials excluded.", |r: &ParticipantRow| Some(r.invalid_trials.to_string())),
    ]
}

/// The `answers` table's columns.
pub fn answer_columns() -> Vec<Column<AnswerRow>> {
    use FieldType::{Boolean, Datetime, Integer, Number, Text};
    vec![
        column("study", Text, "The study's id.", |r: &AnswerRow| Some(r.study.clone())),
        column("participant", Text, "The participant's code.", |r: &AnswerRow| Some(r.participant.clone())),
        column("sequence", Integer, "The participant's sequence of systems in the plan, from 1.", |r: &AnswerRow| {
            r.sequence.map(|v| v.to_string())
        }),
        column("period", Integer, "The block's period (none for a presurvey).", |r: &AnswerRow| {
            r.period.map(|v| v.to_string())
        }),
        column("questionnaire", Text, "The questionnaire's id in the plan.", |r: &AnswerRow| {
            Some(r.questionnaire.clone())
        }),
        column("when", Text, "presurvey or after-block.", |r: &AnswerRow| {
            Some(match r.when {
                When::Presurvey => "presurvey".into(),
                When::AfterBlock => "after-block".into(),
            })
        }),
        column("system", Text, "The block's system (none for a presurvey).", |r: &AnswerRow| {
            r.system.map(|s| s.as_str().to_owned())
        }),
        column("item", Text, "The item's id.", |r: &AnswerRow| Some(r.item.clone())),
        column("construct", Text, "What the item measures.", |r: &AnswerRow| Some(r.construct.clone())),
        column("value", Integer, "The answer as given, on the item's scale.", |r: &AnswerRow| {
            Some(r.value.to_string())
        }),
        column(
            "score",
            Number,
            "The answer scored: scale_min + scale_max − value for a reverse-coded item, else the value.",
            |r: &AnswerRow| Some(r.score.to_string()),
        ),
        column("scale_min", Integer, "The scale's lowest value.", |r: &AnswerRow| Some(r.scale_min.to_string())),
        column("scale_max", Integer, "The scale's highest value.", |r: &AnswerRow| Some(r.scale_max.to_string())),
        column("reverse_coded", Boolean, "Whether the item is reverse-coded.", |r: &AnswerRow| {
            Some(r.reverse_coded.to_string())
        }),
        column("entered_by", Text, "Who entered the answer's newest entry.", |r: &AnswerRow| {
            Some(r.entered_by.clone())
        }),
        column("entered_utc", Datetime, "When (ISO 8601, UTC).", |r: &AnswerRow| Some(r.entered_utc.clone())),
        column(
            "edits",
            Integer,
            "Entries it replaced (corrections); every one is kept in answers.jsonl.",
            |r: &AnswerRow| Some(r.edits.to_string()),
        ),
    ]
}

/// Writes `rows` as CSV to `path`.
fn write_csv<R>(path: &Path, columns: &[Column<R>], rows: &[R]) -> Result<()> {
    let mut writer = csv::Writer::from_path(path).with_context(|| format!("cannot write {}", path.display()))?;
    writer.write_record(columns.iter().map(|c| c.name.as_str()))?;
    for row in rows {
        writer.write_record(columns.iter().map(|c| (c.value)(row).unwrap_or_else(|| NA.to_owned())))?;
    }
    writer.flush().with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// Writes `rows` as Parquet to `path`: one row group, every column
/// optional (a missing value is a null), text as UTF-8, integers as INT64,
/// numbers as DOUBLE, booleans as BOOLEAN, datetimes as INT64 timestamps
/// in ms, UTC; Snappy pages. Each value is the CSV's cell read back, so
/// the two files cannot differ (Rust prints a float's shortest exact form).
fn write_parquet<R>(path: &Path, columns: &[Column<R>], rows: &[R]) -> Result<()> {
    use parquet::basic::{Compression, LogicalType, Repetition, TimeUnit, Type as Physical};
    use parquet::data_type::{BoolType, ByteArray, ByteArrayType, DoubleType, Int64Type};
    use parquet::file::properties::WriterProperties;
    use parquet::file::writer::SerializedFileWriter;
    use parquet::schema::types::Type;
    use std::sync::Arc;

    let fields = columns
        .iter()
        .map(|c| {
            let (physical, logical) = match c.kind {
                FieldType::Text => (Physical::BYTE_ARRAY, Some(LogicalType::String)),
                FieldType::Integer => (Physical::INT64, None),
                FieldType::Number => (Physical::DOUBLE, None),
                FieldType::Boolean => (Physical::BOOLEAN, None),
                FieldType::Datetime => (Physical::INT64, Some(LogicalType::timestamp(true, TimeUnit::MILLIS))),
            };
            Type::primitive_type_builder(&c.name, physical)
                .with_logical_type(logical)
                .with_repetition(Repetition::OPTIONAL)
                .build()
                .map(Arc::new)
        })
        .collect::<Result<Vec<_>, _>>()?;
    let schema = Arc::new(Type::group_type_builder("schema").with_fields(fields).build()?);
    let properties = Arc::new(WriterProperties::builder().set_compression(Compression::SNAPPY).build());
    let file = std::fs::File::create(path).with_context(|| format!("cannot write {}", path.display()))?;
    let mut writer = SerializedFileWriter::new(file, schema, properties)?;
    let mut group = writer.next_row_group()?;
    for c in columns {
        let cells: Vec<Option<String>> = rows.iter().map(|r| (c.value)(r)).collect();
        let levels: Vec<i16> = cells.iter().map(|v| i16::from(v.is_some())).collect();
        let present = cells.iter().flatten();
        let bad = |v: &str| anyhow::anyhow!("{}: {v:?} is no {}", c.name, c.kind.as_str());
        let mut column = group.next_column()?.context("a column for every field")?;
        match c.kind {
            FieldType::Text => {
                let values: Vec<ByteArray> = present.map(|v| ByteArray::from(v.as_str())).collect();
                column.typed::<ByteArrayType>().write_batch(&values, Some(&levels), None)?;
            }
            FieldType::Integer => {
                let values = present.map(|v| v.parse().map_err(|_| bad(v))).collect::<Result<Vec<i64>>>()?;
                column.typed::<Int64Type>().write_batch(&values, Some(&levels), None)?;
            }
            FieldType::Number => {
                let values = present.map(|v| v.parse().map_err(|_| bad(v))).collect::<Result<Vec<f64>>>()?;
                column.typed::<DoubleType>().write_batch(&values, Some(&levels), None)?;
            }
            FieldType::Boolean => {
                let values = present.map(|v| v.parse().map_err(|_| bad(v))).collect::<Result<Vec<bool>>>()?;
                column.typed::<BoolType>().write_batch(&values, Some(&levels), None)?;
            }
            FieldType::Datetime => {
                let iso = time::format_description::well_known::Iso8601::DEFAULT;
                let values = present
                    .map(|v| {
                        let t = time::OffsetDateTime::parse(v, &iso).map_err(|_| bad(v))?;
                        Ok((t.unix_timestamp_nanos() / 1_000_000) as i64)
                    })
                    .collect::<Result<Vec<i64>>>()?;
                column.typed::<Int64Type>().write_batch(&values, Some(&levels), None)?;
            }
        }
        column.close()?;
    }
    group.close()?;
    writer.close()?;
    Ok(())
}

/// Which files the tables go to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TableFormat {
    Csv,
    Parquet,
}

impl TableFormat {
    fn extension(self) -> &'static str {
        match self {
            TableFormat::Csv => "csv",
            TableFormat::Parquet => "parquet",
        }
    }
}

/// A resource of the data package.
fn resource<R>(name: &str, format: TableFormat, columns: &[Column<R>]) -> serde_json::Value {
    let fields: Vec<serde_json::Value> = columns
        .iter()
        .map(|c| json!({"name": c.name, "type": c.kind.as_str(), "description": c.description}))
        .collect();
    let path = format!("{name}.{}", format.extension());
    match format {
        TableFormat::Csv => json!({
            "name": name,
            "path": path,
            "profile": "tabular-data-resource",
            "format": "csv",
            "mediatype": "text/csv",
            "encoding": "utf-8",
            "schema": {"fields": fields, "missingValues": [NA]},
        }),
        TableFormat::Parquet => json!({
            "name": name,
            "path": path,
            "profile": "tabular-data-resource",
            "format": "parquet",
            "mediatype": "application/vnd.apache.parquet",
            "schema": {"fields": fields},
        }),
    }
}

/// Writes the tables and `datapackage.json` into `dir`; returns the files.
pub fn write_package(report: &Report, format: TableFormat, dir: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot make {}", dir.display()))?;
    let (trials, participants, answers) = (trial_columns(), participant_columns(), answer_columns());
    let file = |name: &str| dir.join(format!("{name}.{}", format.extension()));
    let files = [file("trials"), file("participants"), file("answers"), dir.join("datapackage.json")];
    match format {
        TableFormat::Csv => {
            write_csv(&files[0], &trials, &report.trials)?;
            write_csv(&files[1], &participants, &report.participants)?;
            write_csv(&files[2], &answers, &report.answers)?;
        }
        TableFormat::Parquet => {
            write_parquet(&files[0], &trials, &report.trials)?;
            write_parquet(&files[1], &participants, &report.participants)?;
            write_parquet(&files[2], &answers, &report.answers)?;
        }
    }
    let name: String = report
        .study
        .to_lowercase()
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || "._-".contains(c) { c } else { '-' })
        .collect();
    let package = json!({
        "profile": "tabular-data-package",
        "name": name,
        "title": format!("Tandem study {}", report.study),
        "created_by": format!("tandem {}", report.tandem_version),
        "resources": [
            resource("trials", format, &trials),
            resource("participants", format, &participants),
            resource("answers", format, &answers),
        ],
    });
    let text = serde_json::to_string_pretty(&package)? + "\n";
    std::fs::write(&files[3], text).with_context(|| format!("cannot write {}", files[3].display()))?;
    Ok(files.to_vec())
}
