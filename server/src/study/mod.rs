//! A study's folder: its plan (`study.toml`, `tandem_shared::study::plan`)
//! and the trials its sessions recorded. `tandem study` and `tandem serve
//! --study` both read it through here, so that the folder means one thing.
//!
//! Conventions, pinned here (the plan's own are in
//! `tandem_shared::study::progress`):
//! - A session's trials are its marks, all its parts' in order: a trial may
//!   end in a later part than it began.
//! - A trial's participant and system are those its start recorded
//!   (`tandem_shared::protocol::trial`; a session may hold several
//!   participants' trials). A sidecar corrects the whole session: its
//!   study is every trial's.
//! - Recordings from before 0.2, whose starts say neither: the session's
//!   study, and the system it began with changed by every `set_system`
//!   before the trial's start (none is taken while a trial is open).
//! - A file without a summary is left out, and named: it needs `tandem
//!   sessions repair` (or is the session being recorded).
//! - Trials are walked in the order they ended (Unix time); a session's
//!   in their marks' order.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use tandem_shared::protocol::study::Study;
use tandem_shared::protocol::trial::{LoggedMark, MarkedTrial, marked_trials};
use tandem_shared::robot::controller::System;
use tandem_shared::session::metrics::{PartStart, RecordedMetrics, SessionMeter};
use tandem_shared::study::plan::Plan;
use tandem_shared::study::progress::EndedTrial;

use crate::record::{self, IndexedSession};

pub mod answers;
pub mod export;
pub mod report;
pub mod tables;

/// The plan's file name in a study folder.
pub const PLAN_FILE: &str = "study.toml";

/// The command that switches the system, as `/tandem/actions` records it
/// (`crate::live::Command::action`).
const SET_SYSTEM: &str = "set_system";

/// A trial that ended, and where it was recorded.
#[derive(Debug, Clone)]
pub struct RecordedTrial {
    pub ended: EndedTrial,
    /// An invalid trial's reason.
    pub reason: Option<String>,
    /// Its number within its system's block, as its study fields say.
    pub number: Option<u32>,
    /// Its session's id.
    pub session: String,
    /// Its session's files, part by part.
    pub files: Vec<PathBuf>,
    /// The id of the file its start is in: the last part that began at or
    /// before it (`SessionPart::from_s`).
    pub start_file: String,
    /// Its start and end on the session's clock (s).
    pub start_s: f64,
    pub end_s: f64,
    /// Unix ms of the session clock's zero.
    pub session_unix_ms: f64,
    /// Unix ms of its end: the order the plan is walked in.
    pub end_unix_ms: f64,
    /// Table I's figures from its recording, when they were asked for
    /// ([`Measure::Metrics`]).
    pub metrics: Option<RecordedMetrics>,
}

/// Whether [`recorded_trials`] reads the recordings' streams for each
/// trial's metrics (every message of every file), or only the indexes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Measure {
    Marks,
    Metrics,
}

/// The trials the folder's sessions recorded, in the order they ended.
#[derive(Debug, Default)]
pub struct RecordedTrials {
    pub trials: Vec<RecordedTrial>,
    /// Files left out: they have no summary.
    pub left_out: Vec<PathBuf>,
}

/// What reading a study folder's recordings costs, kept to be paid once:
/// each session's meter over the files it has read, and each file's
/// SHA-256. A file is known by its path, length and modification time: a
/// finished file is never written again, and a repair (of a file without
/// a summary, which no reader takes) makes a new one. A session whose
/// known files are no longer the first of its files is read again whole.
#[derive(Debug, Default)]
pub struct ReadCache {
    meters: BTreeMap<String, Metered>,
    digests: BTreeMap<FileStamp, String>,
}

#[derive(Debug)]
struct Metered {
    files: Vec<FileStamp>,
    meter: SessionMeter,
}

#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
struct FileStamp {
    path: PathBuf,
    len: u64,
    modified: Option<std::time::SystemTime>,
}

impl FileStamp {
    fn of(path: &Path) -> Result<FileStamp> {
        let meta = std::fs::metadata(path).with_context(|| format!("cannot read {}", path.display()))?;
        Ok(FileStamp { path: path.to_owned(), len: meta.len(), modified: meta.modified().ok() })
    }
}

impl ReadCache {
    /// `session`'s meter, fed every message of `files` (its parts, in
    /// order, each beginning `at` its [`PartStart`]) and knowing `trials`,
    /// its marked trials. The files not read yet are read on a thread per
    /// core, each on its own, and joined in order.
    fn meter(
        &mut self,
        session: &str,
        files: &[PathBuf],
        at: &[PartStart],
        trials: Vec<MarkedTrial>,
    ) -> Result<&SessionMeter> {
        let stamps = files.iter().map(|f| FileStamp::of(f)).collect::<Result<Vec<_>>>()?;
        let metered = self
            .meters
            .entry(session.to_owned())
            .or_insert_with(|| Metered { files: Vec::new(), meter: SessionMeter::new(Vec::new()) });
        if !stamps.starts_with(&metered.files) {
            *metered = Metered { files: Vec::new(), meter: SessionMeter::new(Vec::new()) };
        }
        metered.meter.know(trials.clone());
        let new = metered.files.len()..stamps.len();
        let read = read_parts(&stamps[new.clone()], &at[new], &trials, |k, part| {
            metered.meter.absorb(part);
            metered.files.push(stamps[k].clone());
        });
        if let Err(e) = read {
            // A file that does not read: the session is read again next time.
            self.meters.remove(session);
            return Err(e);
        }
        Ok(&self.meters[session].meter)
    }

    /// The file's SHA-256, in hex.
    pub fn sha256(&mut self, path: &Path) -> Result<String> {
        let stamp = FileStamp::of(path)?;
        if let Some(digest) = self.digests.get(&stamp) {
            return Ok(digest.clone());
        }
        let digest = sha256_of(path)?;
        self.digests.insert(stamp, digest.clone());
        Ok(digest)
    }
}

fn sha256_of(path: &Path) -> Result<String> {
    use sha2::Digest;
    use std::io::Read;
    let mut file = std::fs::File::open(path).map_err(|e| anyhow!("cannot read {}: {e}", path.display()))?;
    let mut hasher = sha2::Sha256::new();
    let mut buffer = vec![0; 1 << 16];
    loop {
        let n = file.read(&mut buffer)?;
        if n == 0 {
            break;
        }
        hasher.update(&buffer[..n]);
    }
    Ok(hasher.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// Every ended trial of the sessions in `dir`, by the conventions above.
pub fn recorded_trials(dir: &Path, measure: Measure) -> Result<RecordedTrials> {
    recorded_trials_with(dir, measure, &mut ReadCache::default())
}

/// [`recorded_trials`], reading through `cache`.
pub fn recorded_trials_with(dir: &Path, measure: Measure, cache: &mut ReadCache) -> Result<RecordedTrials> {
    let mut sessions: BTreeMap<String, Vec<(PathBuf, IndexedSession)>> = BTreeMap::new();
    // Sidecar corrections per session, by part number: the last part's wins.
    let mut corrected: BTreeMap<String, (u32, Study)> = BTreeMap::new();
    let mut left_out = Vec::new();
    for path in record::session_files(dir).with_context(|| format!("cannot list {}", dir.display()))? {
        let Some(indexed) = record::read_indexed(&path)? else {
            left_out.push(path);
            continue;
        };
        let session = indexed.index.part.as_ref().map_or_else(|| indexed.info.id.clone(), |p| p.session.clone());
        let number = indexed.index.part.as_ref().map_or(0, |p| p.number);
        if let Some(study) = record::read_sidecar(&path)?.and_then(|s| s.current().cloned())
            && corrected.get(&session).is_none_or(|(n, _)| *n < number)
        {
            corrected.insert(session.clone(), (number, study));
        }
        sessions.entry(session).or_default().push((path, indexed));
    }
    let mut trials = Vec::new();
    for (session, mut parts) in sessions {
        parts.sort_by_key(|(_, p)| p.index.part.as_ref().map_or(0, |part| part.number));
        let files: Vec<PathBuf> = parts.iter().map(|(path, _)| path.clone()).collect();
        let parts: Vec<IndexedSession> = parts.into_iter().map(|(_, p)| p).collect();
        let first = &parts[0];
        let started_unix_ms = first.info.started_unix_ms.unwrap_or(0) as f64;
        let marks: Vec<LoggedMark> = parts.iter().flat_map(|p| p.index.trials.iter().cloned()).collect();
        // The last part's study is the session's newest word.
        let recorded_with = parts.last().and_then(|p| p.info.study.clone()).unwrap_or_default();
        let switches: Vec<(f64, System)> = parts
            .iter()
            .flat_map(|p| &p.index.actions)
            .filter(|a| a.action.command == SET_SYSTEM)
            .filter_map(|a| Some((a.session_s, a.action.detail.as_deref()?.parse().ok()?)))
            .collect();
        // A session's trials come one after another, in their marks' order
        // (an older recording's clock could put a trial's end after the
        // next one's).
        let system_of = |trial: &MarkedTrial| {
            let switched = || switches.iter().rev().find(|(at, _)| *at <= trial.start_s).map_or(first.system, |s| s.1);
            trial.system.unwrap_or_else(switched)
        };
        let marked = marked_trials(&marks);
        let measured: Vec<(MarkedTrial, Option<RecordedMetrics>)> = match measure {
            Measure::Marks => marked.into_iter().map(|t| (t, None)).collect(),
            Measure::Metrics => {
                let at = PartStart::of_parts(parts.iter().map(|p| p.index.trials.as_slice()));
                cache.meter(&session, &files, &at, marked)?.metrics(system_of)
            }
        };
        let mut last_end_ms = f64::MIN;
        for (trial, metrics) in measured {
            let (Some(end_s), Some(outcome)) = (trial.end_s, trial.outcome) else { continue };
            last_end_ms = last_end_ms.max(started_unix_ms + end_s * 1000.0);
            let study = corrected.get(&session).map(|(_, s)| s).or(trial.study.as_ref()).unwrap_or(&recorded_with);
            let participant = study.participant.clone();
            let start_file = parts
                .iter()
                .rev()
                .find(|p| p.index.part.as_ref().is_none_or(|part| part.from_s <= trial.start_s))
                .map_or_else(|| first.info.id.clone(), |p| p.info.id.clone());
            trials.push(RecordedTrial {
                ended: EndedTrial { participant, system: system_of(&trial), outcome },
                reason: trial.reason.clone(),
                number: study.trial,
                session: session.clone(),
                files: files.clone(),
                start_file,
                start_s: trial.start_s,
                end_s,
                session_unix_ms: started_unix_ms,
                end_unix_ms: last_end_ms,
                metrics,
            });
        }
    }
    trials.sort_by(|a, b| a.end_unix_ms.total_cmp(&b.end_unix_ms));
    Ok(RecordedTrials { trials, left_out })
}

/// Each file read by a meter of its own, on a thread per core (each file
/// taken by the next free thread), and handed to `absorb` in the files'
/// order as soon as it and those before it are read (a trial carried from
/// one part into the next is then measured, and its samples dropped, as
/// the reading goes: memory stays a few parts' worth). The first file that
/// does not read stops the reading.
fn read_parts(
    files: &[FileStamp],
    at: &[PartStart],
    trials: &[MarkedTrial],
    mut absorb: impl FnMut(usize, SessionMeter),
) -> Result<()> {
    let read = |k: usize| {
        let mut part = SessionMeter::for_part(trials.to_vec(), at[k]);
        feed(&mut part, &files[k].path).map(|()| part)
    };
    let workers = std::thread::available_parallelism().map_or(1, |n| n.get()).min(files.len());
    if workers <= 1 {
        for k in 0..files.len() {
            absorb(k, read(k)?);
        }
        return Ok(());
    }
    let next = std::sync::atomic::AtomicUsize::new(0);
    let stop = std::sync::atomic::AtomicBool::new(false);
    let (done, arrived) = std::sync::mpsc::channel::<(usize, Result<SessionMeter>)>();
    std::thread::scope(|scope| {
        for _ in 0..workers {
            let done = done.clone();
            let (next, stop, read) = (&next, &stop, &read);
            scope.spawn(move || {
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    if k >= files.len() || done.send((k, read(k))).is_err() {
                        return;
                    }
                }
            });
        }
        drop(done);
        let mut waiting = BTreeMap::new();
        let mut wanted = 0;
        for (k, part) in arrived {
            waiting.insert(k, part);
            while let Some(part) = waiting.remove(&wanted) {
                match part {
                    Ok(part) => absorb(wanted, part),
                    Err(e) => {
                        stop.store(true, std::sync::atomic::Ordering::Relaxed);
                        return Err(e);
                    }
                }
                wanted += 1;
            }
        }
        Ok(())
    })
}

/// Feeds `meter` every message of the file at `path`.
fn feed(meter: &mut SessionMeter, path: &Path) -> Result<()> {
    let mut messages = record::FileMessages::open(path)?;
    for message in messages.by_ref() {
        meter
            .add(&message.channel.topic, message.log_time, &message.data)
            .with_context(|| format!("{}: a {} message does not read", path.display(), message.channel.topic))?;
    }
    if let Some(damage) = messages.damage {
        bail!("{}: {damage}", path.display());
    }
    Ok(())
}

/// Writes `dir/study.toml` (the folder is made; an existing plan is never
/// overwritten).
pub fn write_plan(dir: &Path, plan: &Plan) -> Result<PathBuf> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot make {}", dir.display()))?;
    let path = dir.join(PLAN_FILE);
    let body = toml::to_string(plan).context("the plan does not serialise")?;
    let text = format!(
        "# A study's plan, written by `tandem study new` ({}). It may be edited by hand:\n\
         # `tandem study show` checks it. Each participant's blocks run in period order.\n\n{body}",
        env!("CARGO_PKG_VERSION")
    );
    let mut file =
        std::fs::OpenOptions::new().write(true).create_new(true).open(&path).map_err(|e| match e.kind() {
            std::io::ErrorKind::AlreadyExists => {
                anyhow!("{} exists: a study's plan is never overwritten", path.display())
            }
            _ => anyhow!("cannot write {}: {e}", path.display()),
        })?;
    file.write_all(text.as_bytes())
        .and_then(|()| file.sync_all())
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path)
}

/// Reads and checks `dir/study.toml`. An error is one line: the file, the
/// line and column when the parser knows them, the field's path, the problem.
pub fn load_plan(dir: &Path) -> Result<Plan> {
    let path = dir.join(PLAN_FILE);
    let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
    parse_plan(&text).map_err(|e| anyhow!("{}{e}", path.display()))
}

/// The plan in `text`, checked; an error starts with `:line:column: ` when
/// the parser gives a place, else `: `.
pub fn parse_plan(text: &str) -> Result<Plan> {
    let plan: Plan = crate::config::parse_toml_fields(text)?;
    if let Err(e) = plan.check() {
        bail!(": {e}");
    }
    Ok(plan)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;
    use tandem_shared::study::plan::{NewPlan, Order};

    fn plan() -> Plan {
        let new = NewPlan {
            study: "dry-run".into(),
            participants: 4,
            systems: System::ALL.to_vec(),
            trials: 2,
            order: Order::BalancedLatin,
            questionnaires: Vec::new(),
        };
        Plan::new(&new).unwrap()
    }

    /// A session of three parts, its trials carried across them: each part
    /// read by a meter of its own and joined in order gives the figures of
    /// one meter fed every message in turn, to the bit.
    #[test]
    fn parts_read_apart_and_joined_measure_as_one_reading() {
        use tandem_shared::protocol::trial::{LoggedMark, Mark, Outcome, TrialMark};
        use tandem_shared::session::index::SessionPart;
        use tandem_shared::session::topics::{self, JointStates, TimedPoint};

        let config =
            crate::record::session_config(&tandem_shared::robot::workcell::Workcell::default(), Default::default())
                .unwrap();
        let origin = 1_800_000_000_000_000_000u64;
        let ns = |s: f64| origin + (s * 1e9) as u64;
        let config_of = |number: u32, from_s: f64| {
            let part = (number > 1).then(|| SessionPart {
                session: "session-1".into(),
                number,
                previous: None,
                origin_unix_ns: origin,
                from_s,
                trial_starts: Vec::new(),
            });
            serde_json::to_vec(&topics::SessionConfig { simulated: true, part, ..config.clone() }).unwrap()
        };
        let system = Some(System::HitItvt);
        let mark = |t: f64, mark: Mark| TrialMark { t, mark, by: "operator@test".into() };
        let start = |t| mark(t, Mark::Start { system, study: None });
        let end = |t| mark(t, Mark::End { outcome: Outcome::Completed, reason: None });
        // Part 1: trial 0 whole, trial 1 begun; part 2: trial 1 on; part 3:
        // trial 1's end, trial 2 whole.
        let spans = [(0.0, 0.0, 10.0), (1.0, 10.0, 20.0), (2.0, 20.0, 30.0)];
        let mut files: Vec<Vec<(String, u64, Vec<u8>)>> = Vec::new();
        let mut logged: Vec<Vec<LoggedMark>> = Vec::new();
        for (k, (_, from, to)) in spans.iter().enumerate() {
            let mut messages = vec![(topics::CONFIG.to_owned(), ns(*from), config_of(k as u32 + 1, *from))];
            let mut marks = Vec::new();
            let mut push_mark = |s: f64, m: TrialMark, messages: &mut Vec<(String, u64, Vec<u8>)>| {
                marks.push(LoggedMark { session_s: s, mark: m.clone() });
                messages.push((topics::TRIALS.to_owned(), ns(s), serde_json::to_vec(&m).unwrap()));
            };
            if k == 0 {
                push_mark(1.0, start(0.0), &mut messages);
            }
            let mut t = *from + 0.5;
            while t < *to {
                let x = t / 7.0;
                let q = JointStates { t, position: [x, -1.0 + x.sin(), 1.0, 0.2, x.cos(), 0.0], velocity: [0.0; 6] };
                messages.push((topics::JOINT_STATES.to_owned(), ns(t), serde_json::to_vec(&q).unwrap()));
                let wrist = TimedPoint { t, position: nalgebra::Point3::new(x.sin(), x.cos(), 0.1 * x) };
                messages.push((topics::WRIST.to_owned(), ns(t), serde_json::to_vec(&wrist).unwrap()));
                let wrench = json!({"samples": [{"t": t, "force_n": 3.0 + x.sin()}, {"t": t + 0.002, "force_n": 2.0}]});
                messages.push((topics::WRENCH.to_owned(), ns(t), wrench.to_string().into_bytes()));
                t += 0.5;
                if (t - 5.0).abs() < 1e-9 && k == 0 {
                    push_mark(5.0, end(5.0), &mut messages);
                    push_mark(6.0, start(0.0), &mut messages);
                }
                if (t - 21.0).abs() < 1e-9 && k == 2 {
                    push_mark(21.0, end(21.0), &mut messages);
                }
                if (t - 22.0).abs() < 1e-9 && k == 2 {
                    push_mark(22.0, start(0.0), &mut messages);
                }
            }
            if k == 2 {
                push_mark(29.0, end(29.0), &mut messages);
            }
            files.push(messages);
            logged.push(marks);
        }
        let trials = tandem_shared::protocol::trial::marked_trials(&logged.concat());
        assert_eq!(trials.len(), 3);
        let system_of = |t: &MarkedTrial| t.system.unwrap();

        let mut one = SessionMeter::new(trials.clone());
        for (topic, t, data) in files.iter().flatten() {
            one.add(topic, *t, data).unwrap();
        }
        let at = PartStart::of_parts(logged.iter().map(Vec::as_slice));
        assert_eq!(at[1], PartStart { starts: 2, open: Some(1) }, "trial 1 open across part 2");
        let mut joined = SessionMeter::new(trials);
        for (file, at) in files.iter().zip(&at) {
            let mut part = SessionMeter::for_part(joined.metrics(system_of).into_iter().map(|(t, _)| t).collect(), *at);
            for (topic, t, data) in file {
                part.add(topic, *t, data).unwrap();
            }
            joined.absorb(part);
        }
        let (one, joined) = (one.metrics(system_of), joined.metrics(system_of));
        assert!(one.iter().all(|(_, m)| m.as_ref().is_some_and(|m| m.robot_path_m > 0.0 && m.human_path_m > 0.0)));
        assert_eq!(one, joined);
    }

    #[test]
    fn a_written_plan_reads_back_the_same_and_is_never_overwritten() {
        let dir = tempfile::tempdir().unwrap();
        let path = write_plan(dir.path(), &plan()).unwrap();
        assert_eq!(load_plan(dir.path()).unwrap(), plan());
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.starts_with("# A study's plan"), "{text}");
        assert!(text.contains("[[participant.block]]"), "{text}");
        let again = write_plan(dir.path(), &plan()).unwrap_err().to_string();
        assert!(again.contains("never overwritten"), "{again}");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), text, "left as it was");
    }

    #[test]
    fn a_damaged_plan_is_one_line_naming_the_field() {
        let text = toml::to_string(&plan()).unwrap();
        let unknown = text.replacen("system = \"hit-it\"", "system = \"hit-itv\"", 1);
        let e = parse_plan(&unknown).unwrap_err().to_string();
        assert!(e.contains(".block[") && e.contains("].system: ") && e.contains("hit-itv"), "{e}");
        assert!(e.starts_with(':') && !e.contains('\n'), "{e}");
        let line: usize = e[1..].split(':').next().unwrap().parse().unwrap();
        assert!(unknown.lines().nth(line - 1).unwrap().contains("hit-itv"), "the line is the system's: {e}");
        let typo = text.replacen("trials_per_system", "trial_per_system", 1);
        let e = parse_plan(&typo).unwrap_err().to_string();
        assert!(e.contains("trial_per_system") && !e.contains('\n'), "{e}");
        let broken = text.replacen("sequence = 2", "sequence = [", 1);
        let e = parse_plan(&broken).unwrap_err().to_string();
        assert!(e.starts_with(':') && !e.contains('\n'), "{e}");
        let period = text.replacen("period = 2", "period = 5", 1);
        let e = parse_plan(&period).unwrap_err().to_string();
        assert!(e.starts_with(": participant[0].block[1].period: is 5"), "{e}");
    }
}
