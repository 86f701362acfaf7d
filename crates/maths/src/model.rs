//! The versioned model file (JSON): the database, the metric, `α_m`, `α_s` and the
//! bounds inside which environment states are accepted. Every binary loads it with
//! [`Model::load`]; a file of another format or version is a clear error.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::blend::{BlendError, BlendParams, BlendedPolicy, WeightFilter};
use crate::db::TrajectoryDb;
use crate::metric::Metric;

/// The `format` field every model file carries.
pub const MODEL_FORMAT: &str = "reblend-model";
/// The model-file version this build reads and writes.
pub const MODEL_VERSION: u32 = 1;

/// The largest model file [`Model::load`] reads: 64 MiB (a 12-entry, 7-DoF, 74-basis model
/// is about 0.2 MB; reblendd's `models.max_file_mib` may set a smaller cap).
pub const MAX_FILE_BYTES: u64 = 64 << 20;

/// Why a model could not be loaded, saved or used.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named by their messages
pub enum ModelError {
    /// Reading or writing failed. (Not a `#[source]`: the message already says it, and
    /// an error chain would print the OS error twice.)
    #[error("{}: {error}", path.display())]
    Io { path: PathBuf, error: std::io::Error },
    /// The path is not a regular file (a FIFO, a device, a directory): never read.
    #[error("{}: is {kind}, not a regular file: a model must be a file", path.display())]
    NotAFile { path: PathBuf, kind: &'static str },
    /// Larger than the cap.
    #[error("{}: {size} bytes is more than the {max} bytes a model file may have", path.display())]
    TooLarge { path: PathBuf, size: u64, max: u64 },
    /// Not JSON, or a field is missing, unknown or of the wrong type.
    #[error("{}: not a valid model file: {reason}", path.display())]
    Parse { path: PathBuf, reason: String },
    /// Another kind of file.
    #[error("{}: format is {found:?}, expected {MODEL_FORMAT:?}", path.display())]
    Format { path: PathBuf, found: String },
    /// A version this build does not read.
    #[error("{}: model version {found} is not supported (this reblend reads version {MODEL_VERSION})", path.display())]
    Version { path: PathBuf, found: u64 },
    /// Fields that parse but do not fit together.
    #[error("invalid model: {0}")]
    Invalid(String),
}

/// Axis-aligned bounds on the environment state: updates outside are rejected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateBounds {
    /// Lower bound per component.
    pub lo: Vec<f64>,
    /// Upper bound per component.
    pub hi: Vec<f64>,
}

impl StateBounds {
    /// The database's bounding box widened by half its extent on every side (and by 1
    /// where the extent is 0).
    pub fn around(db: &TrajectoryDb) -> Self {
        let n = db.state_dim();
        let (mut lo, mut hi) = (vec![f64::INFINITY; n], vec![f64::NEG_INFINITY; n]);
        for e in db.entries() {
            for i in 0..n {
                lo[i] = lo[i].min(e.q[i]);
                hi[i] = hi[i].max(e.q[i]);
            }
        }
        for i in 0..n {
            let pad = if hi[i] > lo[i] { 0.5 * (hi[i] - lo[i]) } else { 1.0 };
            lo[i] -= pad;
            hi[i] += pad;
        }
        Self { lo, hi }
    }

    /// True if `q` lies inside (inclusive). Allocation-free.
    pub fn contains(&self, q: &[f64]) -> bool {
        q.len() == self.lo.len() && q.iter().zip(&self.lo).zip(&self.hi).all(|((v, lo), hi)| v >= lo && v <= hi)
    }
}

/// A loaded, validated model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Model {
    /// Always [`MODEL_FORMAT`].
    pub format: String,
    /// Always [`MODEL_VERSION`].
    pub version: u32,
    /// The task this model was built for, if it is a built-in one (`"obstacle"`).
    #[serde(default)]
    pub task: Option<String>,
    /// The trajectory database.
    pub db: TrajectoryDb,
    /// The metric blending uses.
    pub metric: Metric,
    /// The metric before reinforcement learning, if the model was refined.
    #[serde(default)]
    pub initial_metric: Option<Metric>,
    /// `α_m` of eq. 3.
    pub alpha_m: f64,
    /// `α_s` of eq. 12 \[1/s\].
    pub alpha_s: f64,
    /// Accepted environment states.
    pub q_bounds: StateBounds,
}

#[derive(Deserialize)]
struct Header {
    format: Option<String>,
    version: Option<u64>,
}

impl Model {
    /// A model with the identity metric, `α_m = 1`, `α_s = 1` \[1/s\] and bounds around
    /// the database.
    pub fn new(db: TrajectoryDb, task: Option<String>) -> Self {
        let n = db.state_dim();
        let q_bounds = StateBounds::around(&db);
        Self {
            format: MODEL_FORMAT.into(),
            version: MODEL_VERSION,
            task,
            db,
            metric: Metric::identity(n),
            initial_metric: None,
            alpha_m: 1.0,
            alpha_s: 1.0,
            q_bounds,
        }
    }

    /// Checks that the parts fit together.
    pub fn validate(&self) -> Result<(), ModelError> {
        let n = self.db.state_dim();
        for (what, m) in [("metric", Some(&self.metric)), ("initial_metric", self.initial_metric.as_ref())] {
            if let Some(m) = m
                && m.dim() != n
            {
                return Err(ModelError::Invalid(format!("{what} has dimension {}, the states have {n}", m.dim())));
            }
        }
        if !(self.alpha_m.is_finite() && self.alpha_m >= 0.0) {
            return Err(ModelError::Invalid(format!("alpha_m = {} must be finite and ≥ 0", self.alpha_m)));
        }
        if !(self.alpha_s.is_finite() && self.alpha_s > 0.0) {
            return Err(ModelError::Invalid(format!("alpha_s = {} must be finite and > 0", self.alpha_s)));
        }
        let b = &self.q_bounds;
        if b.lo.len() != n || b.hi.len() != n {
            return Err(ModelError::Invalid(format!("q_bounds must have {n} components")));
        }
        if b.lo.iter().zip(&b.hi).any(|(lo, hi)| !(lo.is_finite() && hi.is_finite() && lo <= hi)) {
            return Err(ModelError::Invalid("q_bounds: every lo must be finite and ≤ its hi".into()));
        }
        // The bounds are where the daemon accepts states: its own demonstrations lie there.
        if let Some((k, e)) = self.db.entries().iter().enumerate().find(|(_, e)| !b.contains(&e.q)) {
            return Err(ModelError::Invalid(format!(
                "q_bounds (lo {:?}, hi {:?}) exclude entry {k}'s q {:?}: the bounds must hold the model's own states",
                b.lo, b.hi, e.q
            )));
        }
        Ok(())
    }

    /// Reads and validates a model file of at most [`MAX_FILE_BYTES`] (see [`Model::load_bounded`]).
    pub fn load(path: &Path) -> Result<Self, ModelError> {
        Self::load_bounded(path, MAX_FILE_BYTES)
    }

    /// Reads and validates the model file at `path`, which must be a regular file of at
    /// most `max_bytes`. Its kind is checked on an `O_PATH` handle (no open() of a device
    /// or FIFO ever runs, no race with a rename); a FIFO, a device or a directory is refused
    /// unread, the file is then opened through the handle without blocking, and no more
    /// than `max_bytes + 1` bytes are ever read (`/dev/zero` cannot fill the memory).
    pub fn load_bounded(path: &Path, max_bytes: u64) -> Result<Self, ModelError> {
        use std::io::Read as _;
        use std::os::unix::fs::{FileTypeExt as _, OpenOptionsExt as _};
        let io = |error| ModelError::Io { path: path.into(), error };
        // O_PATH: a handle on the file without opening it, so a device's open() (which may
        // do something) never runs; the kind is checked on that handle (fstat, no race with a
        // rename), and only a regular file is then opened for reading, through the handle.
        let handle = std::fs::OpenOptions::new().read(true).custom_flags(libc::O_PATH).open(path).map_err(io)?;
        let meta = handle.metadata().map_err(io)?;
        let t = meta.file_type();
        let kind = if t.is_file() {
            None
        } else if t.is_dir() {
            Some("a directory")
        } else if t.is_fifo() {
            Some("a FIFO")
        } else if t.is_char_device() || t.is_block_device() {
            Some("a device")
        } else if t.is_socket() {
            Some("a socket")
        } else {
            Some("not a file")
        };
        if let Some(kind) = kind {
            return Err(ModelError::NotAFile { path: path.into(), kind });
        }
        if meta.len() > max_bytes {
            return Err(ModelError::TooLarge { path: path.into(), size: meta.len(), max: max_bytes });
        }
        let file = std::fs::OpenOptions::new()
            .read(true)
            .custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY)
            .open(format!("/proc/self/fd/{}", std::os::fd::AsRawFd::as_raw_fd(&handle)))
            .map_err(io)?;
        let mut bytes = Vec::with_capacity(meta.len() as usize);
        file.take(max_bytes.saturating_add(1)).read_to_end(&mut bytes).map_err(io)?;
        if bytes.len() as u64 > max_bytes {
            // It grew while being read.
            return Err(ModelError::TooLarge { path: path.into(), size: bytes.len() as u64, max: max_bytes });
        }
        let text = String::from_utf8(bytes)
            .map_err(|_| ModelError::Parse { path: path.into(), reason: "not UTF-8 text".into() })?;
        Self::from_json(&text, path)
    }

    /// Parses and validates model JSON; `path` only names the source in errors.
    pub fn from_json(text: &str, path: &Path) -> Result<Self, ModelError> {
        let parse = |e: serde_json::Error| ModelError::Parse { path: path.into(), reason: e.to_string() };
        let header: Header = serde_json::from_str(text).map_err(parse)?;
        match header.format.as_deref() {
            Some(MODEL_FORMAT) => {}
            found => return Err(ModelError::Format { path: path.into(), found: found.unwrap_or("<missing>").into() }),
        }
        match header.version {
            Some(v) if v == u64::from(MODEL_VERSION) => {}
            Some(found) => return Err(ModelError::Version { path: path.into(), found }),
            None => return Err(ModelError::Parse { path: path.into(), reason: "missing field `version`".into() }),
        }
        let model: Model = serde_json::from_str(text).map_err(parse)?;
        model.validate()?;
        Ok(model)
    }

    /// Writes the model as JSON, atomically (a temporary file renamed over the target),
    /// so an interrupted write never leaves a truncated model behind.
    pub fn save(&self, path: &Path) -> Result<(), ModelError> {
        self.validate()?;
        let io = |error| ModelError::Io { path: path.into(), error };
        let json = serde_json::to_string_pretty(self).map_err(|e| ModelError::Invalid(e.to_string()))?;
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(".tmp");
        let tmp = PathBuf::from(tmp);
        std::fs::write(&tmp, json + "\n").map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// The blend parameters stored in the model, with the given filter.
    pub fn blend_params(&self, filter: WeightFilter) -> BlendParams {
        BlendParams { alpha_m: self.alpha_m, alpha_s: self.alpha_s, filter }
    }

    /// A blended policy over this model's database with `metric` (default: the model's).
    pub fn policy(&self, metric: Option<&Metric>, filter: WeightFilter) -> Result<BlendedPolicy, BlendError> {
        BlendedPolicy::new(&self.db, metric.unwrap_or(&self.metric), self.blend_params(filter))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("reblend-model-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    /// Found by hand: `basis` = 7⁻¹ mod 2⁶⁴ with one weight made DoF × basis wrap to 1 in
    /// release, passed validation, and the blend panicked. Now a clear error.
    #[test]
    fn a_basis_count_whose_product_wraps_is_refused_not_a_panic() {
        let dmp = |g: f64| crate::dmp::Dmp::from_parts(3.0, vec![0.0; 7], vec![0.0; 7], vec![g; 7], 2, vec![0.0; 14]);
        let entries =
            (0..2).map(|k| crate::db::Entry { q: vec![k as f64, 0.0], dmp: dmp(0.1 * k as f64).unwrap() }).collect();
        let m = Model::new(crate::db::TrajectoryDb::new(entries).unwrap(), None);
        let mut v: serde_json::Value = serde_json::from_str(&serde_json::to_string(&m).unwrap()).unwrap();
        let entries = v["db"].as_array_mut().expect("db: the entries");
        for e in entries {
            e["dmp"]["basis"] = serde_json::json!(7905747460161236407u64);
            e["dmp"]["weights"] = serde_json::json!([0.0]);
        }
        let e = Model::from_json(&v.to_string(), Path::new("wrap.json")).unwrap_err().to_string();
        assert!(e.contains("basis") && e.contains("more than"), "{e}");
    }

    /// State bounds that leave out one of the model's own demonstrations are refused: the
    /// daemon would reject the very states the database solves.
    #[test]
    fn bounds_must_hold_the_models_own_states() {
        let dmp = |g: f64| crate::dmp::Dmp::from_parts(3.0, vec![0.0; 7], vec![0.0; 7], vec![g; 7], 2, vec![0.0; 14]);
        let entries =
            (0..2).map(|k| crate::db::Entry { q: vec![k as f64, 0.0], dmp: dmp(0.1 * k as f64).unwrap() }).collect();
        let mut m = Model::new(crate::db::TrajectoryDb::new(entries).unwrap(), None);
        assert!(m.validate().is_ok());
        m.q_bounds = StateBounds { lo: vec![5.0, 5.0], hi: vec![5.0, 5.0] };
        let e = m.validate().unwrap_err().to_string();
        assert!(e.contains("exclude entry 0's q [0.0, 0.0]"), "{e}");
        m.q_bounds = StateBounds { lo: vec![0.0, 0.0], hi: vec![1.0, 0.0] };
        assert!(m.validate().is_ok(), "bounds are inclusive");
    }

    #[test]
    fn only_a_regular_file_within_the_cap_is_read() {
        let d = temp("paths");
        let fifo = d.join("fifo");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: mkfifo with a valid NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        // A FIFO with no writer: opening it for reading used to block for ever.
        let e = Model::load(&fifo).unwrap_err().to_string();
        assert!(e.contains("a FIFO, not a regular file"), "{e}");
        let e = Model::load(Path::new("/dev/zero")).unwrap_err().to_string();
        assert!(e.contains("a device, not a regular file"), "{e}");
        assert!(Model::load(&d).unwrap_err().to_string().contains("a directory"));
        let big = d.join("big.json");
        std::fs::write(&big, vec![b' '; 2000]).unwrap();
        let e = Model::load_bounded(&big, 1000).unwrap_err().to_string();
        assert!(e.contains("2000 bytes is more than the 1000"), "{e}");
        // A missing file: the OS error once (it is not also the error's source).
        let e = ModelError::Io { path: "x".into(), error: std::io::Error::from_raw_os_error(2) };
        assert!(std::error::Error::source(&e).is_none());
        let _ = std::fs::remove_dir_all(d);
    }
}
