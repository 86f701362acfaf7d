//! The recorder thread: takes the RT thread's record events from their ring and writes
//! them to the MCAP file a client named (`reblend record start FILE` / `stop`); the file
//! format is `reblend_record`'s. It never blocks the RT thread: a full ring loses events,
//! counted, and the stop reply says so.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

use reblend_ipc::ReplyCode;
use reblend_record::{LoadedModel, Recorder, SessionInfo};
use reblend_rt::RecordEvent;

use crate::service::Shared;

/// What a recording whose write failed keeps (the writer ends a chunk after the session).
const KEPT: &str = "the rest of the run is not recorded; the file keeps what was written before it (`reblend replay` reads it, `reblend record recover` makes it a complete MCAP file)";

/// Events the ring holds: 16 s of ticks at 1 kHz (the recorder drains it every 2 ms),
/// 10 MB. Under lwr-sim's lockstep the ticks come 6 to 75 times faster, and the recorder
/// shares the CPUs with the pair: 4096 (0.05 to 0.7 s of lockstep) lost events on a busy
/// 2-CPU CI host.
pub const RING: usize = 16384;

/// How often a recorder that records drains the ring.
const DRAIN_EVERY: Duration = Duration::from_millis(2);

/// The recorder's longest sleep while nothing is recorded: the RT thread pushes no events
/// then, and a start request wakes it at once. (It drained every 2 ms regardless, 500
/// wake-ups a second beside the RT thread.)
const IDLE: Duration = Duration::from_millis(100);

/// The models the recorder may need to attach: the one in force, and the one a swap in
/// flight brings (set before the swap is handed to the RT thread, so the recorder has it
/// when the RT thread's swap event arrives).
#[derive(Default)]
pub struct Models {
    /// The model in force.
    pub current: Option<LoadedModel>,
    /// The model of the last swap handed to the RT thread.
    pub next: Option<LoadedModel>,
}

/// Why the recorder did not do what it was asked: the reply code follows from the kind.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RecordError {
    /// A stop without a recording: refused, nothing is wrong.
    NotRecording,
    /// A start while recording (to this file): refused, stop it first.
    AlreadyRecording(PathBuf),
    /// The file could not be made or written, or the recorder thread is gone.
    Failed(String),
}

impl RecordError {
    /// The reply code a client gets.
    pub fn code(&self) -> ReplyCode {
        match self {
            RecordError::NotRecording | RecordError::AlreadyRecording(_) => ReplyCode::Refused,
            RecordError::Failed(_) => ReplyCode::Failed,
        }
    }
}

impl std::fmt::Display for RecordError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RecordError::NotRecording => f.write_str("not recording"),
            RecordError::AlreadyRecording(p) => write!(f, "already recording to {}: stop it first", p.display()),
            RecordError::Failed(e) => f.write_str(e),
        }
    }
}

/// What the recorder answers.
pub type RecordResult = Result<String, RecordError>;

/// A request to the recorder thread.
pub enum Msg {
    /// Record into this new file.
    Start { path: PathBuf, reply: mpsc::Sender<RecordResult> },
    /// Finish the recording.
    Stop { reply: mpsc::Sender<RecordResult> },
}

/// The command thread's handle on the recorder.
pub struct Handle {
    /// Requests.
    pub tx: mpsc::Sender<Msg>,
    /// The models (see [`Models`]).
    pub models: Arc<Mutex<Models>>,
}

impl Handle {
    /// Starts recording to `path` (absolute; it must not exist).
    pub fn start(&self, path: &Path) -> RecordResult {
        self.ask(|reply| Msg::Start { path: path.to_path_buf(), reply })
    }

    /// Notes the model a swap about to be handed to the RT thread brings in.
    pub fn swapping(&self, model: &LoadedModel) {
        if let Ok(mut m) = self.models.lock() {
            m.next = Some(model.clone());
        }
    }

    /// Notes the model now in force.
    pub fn swapped(&self, model: LoadedModel) {
        if let Ok(mut m) = self.models.lock() {
            m.current = Some(model);
        }
    }

    /// Ends the recording; the reply counts what the file holds.
    pub fn stop(&self) -> RecordResult {
        self.ask(|reply| Msg::Stop { reply })
    }

    fn ask(&self, msg: impl FnOnce(mpsc::Sender<RecordResult>) -> Msg) -> RecordResult {
        let (tx, rx) = mpsc::channel();
        self.tx.send(msg(tx)).map_err(|_| RecordError::Failed("the recorder thread is gone".into()))?;
        rx.recv_timeout(Duration::from_secs(5))
            .map_err(|_| RecordError::Failed("the recorder thread did not answer within 5 s".into()))?
    }
}

struct Active {
    recorder: Recorder<BufWriter<File>>,
    path: PathBuf,
    lost_at_start: u64,
    failed: Option<String>,
}

/// The recorder thread's loop, until shutdown (a recording in progress is finished).
pub fn recorder_thread(
    info: SessionInfo,
    shared: Arc<Shared>,
    on: Arc<AtomicBool>,
    lost: Arc<AtomicU64>,
    models: Arc<Mutex<Models>>,
    rx: mpsc::Receiver<Msg>,
    mut events: rtrb::Consumer<RecordEvent>,
) {
    let mut active: Option<Active> = None;
    let mut flushed = Instant::now();
    loop {
        let msg = rx.recv_timeout(if active.is_some() { DRAIN_EVERY } else { IDLE });
        drain(&mut events, &mut active, &models);
        // A daemon killed while recording leaves a file readable up to its last chunk.
        if flushed.elapsed() >= reblend_record::FLUSH_EVERY {
            flushed = Instant::now();
            if let Some(a) = active.as_mut()
                && a.failed.is_none()
                && let Err(err) = a.recorder.flush()
            {
                eprintln!("reblendd: recording to {}: {err}; {KEPT}", a.path.display());
                a.failed = Some(err);
            }
        }
        match msg {
            Ok(Msg::Start { path, reply }) => {
                let answer = if let Some(a) = &active {
                    Err(RecordError::AlreadyRecording(a.path.clone()))
                } else {
                    let model = models.lock().map(|m| m.current.clone()).unwrap_or(None);
                    match create(&path).and_then(|file| {
                        Recorder::new(BufWriter::new(file), info.clone(), model)
                            .map_err(|e| format!("{}: {e}", path.display()))
                    }) {
                        Ok(recorder) => {
                            let msg = format!("recording to {}", path.display());
                            let lost_at_start = lost.load(Ordering::Relaxed);
                            active = Some(Active { recorder, path, lost_at_start, failed: None });
                            on.store(true, Ordering::Release);
                            Ok(msg)
                        }
                        Err(e) => Err(RecordError::Failed(e)),
                    }
                };
                let _ = reply.send(answer);
            }
            Ok(Msg::Stop { reply }) => {
                let answer = match active.take() {
                    None => Err(RecordError::NotRecording),
                    Some(a) => {
                        on.store(false, Ordering::Release);
                        Ok(finish(a, &mut events, &models, &lost))
                    }
                };
                let _ = reply.send(answer.and_then(|r| r.map_err(RecordError::Failed)));
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                // The command thread ended: the daemon is shutting down.
                if let Some(a) = active.take() {
                    on.store(false, Ordering::Release);
                    match finish(a, &mut events, &models, &lost) {
                        Ok(m) => eprintln!("reblendd: {m}"),
                        Err(e) => eprintln!("reblendd: recording: {e}"),
                    }
                }
                return;
            }
        }
        if shared.shutdown.load(Ordering::Relaxed) && events.is_abandoned() && active.is_none() {
            return;
        }
    }
}

/// Creates the recording's file: a new one, in a directory that exists.
fn create(path: &Path) -> Result<File, String> {
    match path.parent() {
        Some(dir) if dir.is_dir() => {}
        _ => return Err(format!("{}: its directory does not exist", path.display())),
    }
    std::fs::OpenOptions::new().write(true).create_new(true).open(path).map_err(|e| {
        if e.kind() == std::io::ErrorKind::AlreadyExists {
            format!("{} exists: a recording never overwrites a file", path.display())
        } else {
            format!("{}: {e}", path.display())
        }
    })
}

fn drain(events: &mut rtrb::Consumer<RecordEvent>, active: &mut Option<Active>, models: &Mutex<Models>) {
    while let Ok(e) = events.pop() {
        let Some(a) = active.as_mut() else { continue }; // the tail of a stopped recording
        if a.failed.is_some() {
            continue;
        }
        if let RecordEvent::Command { what: reblend_rt::record::RecordedCommand::Swap, ok: true, .. } = e
            && let Some(m) = models.lock().ok().and_then(|m| m.next.clone())
        {
            a.recorder.model_loaded(m);
        }
        if let Err(err) = a.recorder.write(&e) {
            eprintln!("reblendd: recording to {}: {err}; {KEPT}", a.path.display());
            a.failed = Some(err);
        }
    }
}

/// Waits for the RT thread's End event (1 s at most), then finishes the file.
fn finish(
    a: Active,
    events: &mut rtrb::Consumer<RecordEvent>,
    models: &Mutex<Models>,
    lost: &AtomicU64,
) -> Result<String, String> {
    let deadline = Instant::now() + Duration::from_secs(1);
    let mut slot = Some(a);
    while slot.as_ref().is_some_and(|a| !a.recorder.ended()) && Instant::now() < deadline && !events.is_abandoned() {
        std::thread::sleep(Duration::from_millis(1));
        drain(events, &mut slot, models);
    }
    drain(events, &mut slot, models);
    let Some(a) = slot else { return Err("the recording vanished while finishing".into()) };
    let lost_now = lost.load(Ordering::Relaxed) - a.lost_at_start;
    if let Some(e) = a.failed {
        return Err(format!("{}: {e}; {KEPT}", a.path.display()));
    }
    let counts = a.recorder.finish().map_err(|e| format!("{}: {e}", a.path.display()))?;
    let complete = if lost_now == 0 {
        "0 events lost".to_string()
    } else {
        format!("{lost_now} events LOST (the RT thread's ring was full): a replay of this file will differ")
    };
    Ok(format!("recorded to {}: {counts}; {complete}", a.path.display()))
}
