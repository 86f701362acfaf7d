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

/// Why a model could not be loaded, saved or used.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named by their messages
pub enum ModelError {
    /// Reading or writing failed.
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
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
        Ok(())
    }

    /// Reads and validates a model file.
    pub fn load(path: &Path) -> Result<Self, ModelError> {
        let text = std::fs::read_to_string(path).map_err(|source| ModelError::Io { path: path.into(), source })?;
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
        let io = |source| ModelError::Io { path: path.into(), source };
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
