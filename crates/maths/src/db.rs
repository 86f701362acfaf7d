//! The trajectory database: `M` entries, each an environment state `q_k ∈ R^N` and
//! the DMP that solves the task there (its duration is the DMP's `τ`).
//!
//! Built from a task generator ([`TrajectoryDb::fit`]) or from recorded demonstrations
//! listed in a manifest ([`TrajectoryDb::from_manifest`]):
//!
//! ```toml
//! # manifest.toml — paths are relative to this file
//! [[demo]]
//! csv = "reach_00.csv"   # columns: t, dof0, dof1, … (a header line first)
//! q = [0.6, 0.5]
//! ```

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::dmp::{Dmp, DmpError};
use crate::trajectory::{Trajectory, TrajectoryError};

/// Why a database could not be built or loaded.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named by their messages
pub enum DbError {
    /// A database needs at least one entry.
    #[error("the database has no entries")]
    Empty,
    /// Entries disagree on a dimension.
    #[error("entry {entry}: {what} is {got}, entry 0 has {expected}")]
    Inconsistent { entry: usize, what: &'static str, got: usize, expected: usize },
    /// An environment state with a NaN or infinite component.
    #[error("entry {entry}: q has a non-finite component")]
    NonFiniteQ { entry: usize },
    /// Two entries share the same environment state.
    #[error("entries {a} and {b} have the same q {q:?}")]
    DuplicateQ { a: usize, b: usize, q: Vec<f64> },
    /// A DMP is malformed. (The causes are not `source`s: the message holds them
    /// already, and a chained source would print them twice.)
    #[error("entry {entry}: {error}")]
    Dmp { entry: usize, error: DmpError },
    /// A demonstration is malformed.
    #[error("demonstration {entry}: {error}")]
    Demo { entry: usize, error: TrajectoryError },
    /// A file could not be read.
    #[error("cannot read {}: {error}", path.display())]
    Io { path: PathBuf, error: std::io::Error },
    /// An entry's environment state has no component.
    #[error("entry {entry}: q is empty (an environment state has at least one component)")]
    EmptyQ { entry: usize },
    /// A manifest is not valid TOML or has unknown/missing keys.
    #[error("{}: {reason}", path.display())]
    Manifest { path: PathBuf, reason: String },
    /// A CSV file is malformed at a line.
    #[error("{}:{line}: {reason}", path.display())]
    Csv { path: PathBuf, line: usize, reason: String },
}

/// One database entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Entry {
    /// Environment state `q_k` the trajectory solves.
    pub q: Vec<f64>,
    /// Its policy.
    pub dmp: Dmp,
}

/// A validated database: non-empty; every entry with the same `N`, `F` and basis
/// count; every `q` finite and distinct.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "Vec<Entry>", into = "Vec<Entry>")]
pub struct TrajectoryDb {
    entries: Vec<Entry>,
}

impl TryFrom<Vec<Entry>> for TrajectoryDb {
    type Error = DbError;
    fn try_from(entries: Vec<Entry>) -> Result<Self, DbError> {
        Self::new(entries)
    }
}

impl From<TrajectoryDb> for Vec<Entry> {
    fn from(db: TrajectoryDb) -> Self {
        db.entries
    }
}

impl TrajectoryDb {
    /// Validates and wraps entries.
    pub fn new(entries: Vec<Entry>) -> Result<Self, DbError> {
        let first = entries.first().ok_or(DbError::Empty)?;
        let (n, f, b) = (first.q.len(), first.dmp.dofs(), first.dmp.basis());
        if n == 0 {
            return Err(DbError::EmptyQ { entry: 0 });
        }
        for (k, e) in entries.iter().enumerate() {
            e.dmp.validate().map_err(|error| DbError::Dmp { entry: k, error })?;
            for (what, got, expected) in
                [("state dimension", e.q.len(), n), ("DoF count", e.dmp.dofs(), f), ("basis count", e.dmp.basis(), b)]
            {
                if got != expected {
                    return Err(DbError::Inconsistent { entry: k, what, got, expected });
                }
            }
            if e.q.iter().any(|v| !v.is_finite()) {
                return Err(DbError::NonFiniteQ { entry: k });
            }
        }
        // Sorted by state (ties by index; −0 as 0, as `==` sees it): equal states are
        // neighbours, and the first pair reported is the one a pairwise search finds first.
        let key = |k: usize| entries[k].q.iter().map(|v| v + 0.0);
        let mut order: Vec<usize> = (0..entries.len()).collect();
        order.sort_by(|&a, &b| {
            key(a).zip(key(b)).map(|(x, y)| x.total_cmp(&y)).find(|o| o.is_ne()).unwrap_or(a.cmp(&b))
        });
        let first = order.windows(2).filter(|p| entries[p[0]].q == entries[p[1]].q).map(|p| (p[0], p[1])).min();
        if let Some((a, b)) = first {
            return Err(DbError::DuplicateQ { a, b, q: entries[a].q.clone() });
        }
        Ok(Self { entries })
    }

    /// Fits one DMP with `basis` basis functions to each `(q, demonstration)`.
    pub fn fit(demos: &[(Vec<f64>, Trajectory)], basis: usize) -> Result<Self, DbError> {
        let entries = demos
            .iter()
            .enumerate()
            .map(|(k, (q, demo))| {
                let dmp = Dmp::fit(demo, basis).map_err(|error| DbError::Dmp { entry: k, error })?;
                Ok(Entry { q: q.clone(), dmp })
            })
            .collect::<Result<Vec<_>, DbError>>()?;
        Self::new(entries)
    }

    /// Reads a manifest and its CSV demonstrations (see the module docs) and fits them.
    pub fn from_manifest(path: &Path, basis: usize) -> Result<Self, DbError> {
        let demos = read_manifest(path)?;
        Self::fit(&demos, basis)
    }

    /// Number of entries `M`.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Never true: a database has at least one entry.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Environment-state dimension `N`.
    pub fn state_dim(&self) -> usize {
        self.entries[0].q.len()
    }

    /// Degrees of freedom `F`.
    pub fn dofs(&self) -> usize {
        self.entries[0].dmp.dofs()
    }

    /// Basis functions per DoF.
    pub fn basis(&self) -> usize {
        self.entries[0].dmp.basis()
    }

    /// The entries.
    pub fn entries(&self) -> &[Entry] {
        &self.entries
    }

    /// All `q_k`, row-major `M × N`.
    pub fn qs_flat(&self) -> Vec<f64> {
        self.entries.iter().flat_map(|e| e.q.iter().copied()).collect()
    }

    /// Each DMP rolled out over its own duration at `samples` stamps.
    pub fn rollouts(&self, samples: usize) -> Result<Vec<Trajectory>, DbError> {
        self.entries
            .iter()
            .enumerate()
            .map(|(k, e)| e.dmp.rollout(e.dmp.tau(), samples).map_err(|error| DbError::Demo { entry: k, error }))
            .collect()
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawManifest {
    demo: Vec<RawDemo>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDemo {
    csv: PathBuf,
    q: Vec<f64>,
}

/// Reads a manifest: the `(q, trajectory)` of every `[[demo]]`, CSV paths relative to
/// the manifest's folder.
pub fn read_manifest(path: &Path) -> Result<Vec<(Vec<f64>, Trajectory)>, DbError> {
    let text = std::fs::read_to_string(path).map_err(|error| DbError::Io { path: path.into(), error })?;
    let dir = path.parent().unwrap_or(Path::new("."));
    parse_manifest(&text, path)?.into_iter().map(|(q, csv)| Ok((q, read_csv(&dir.join(csv))?))).collect()
}

/// Parses a manifest's text (errors name `path`): the `(q, csv path)` of every `[[demo]]`,
/// with every `q` finite. The CSV paths are returned as written (relative to the manifest).
pub fn parse_manifest(text: &str, path: &Path) -> Result<Vec<(Vec<f64>, PathBuf)>, DbError> {
    let raw: RawManifest =
        toml::from_str(text).map_err(|e| DbError::Manifest { path: path.into(), reason: e.to_string() })?;
    if raw.demo.is_empty() {
        return Err(DbError::Manifest { path: path.into(), reason: "no [[demo]] entries".into() });
    }
    raw.demo
        .into_iter()
        .enumerate()
        .map(|(k, d)| {
            if let Some(i) = d.q.iter().position(|v| !v.is_finite()) {
                return Err(DbError::Manifest {
                    path: path.into(),
                    reason: format!("demo {k} ({}): q[{i}] is not finite", d.csv.display()),
                });
            }
            Ok((d.q, d.csv))
        })
        .collect()
}

/// Reads a demonstration CSV: a header line whose first column is `t`, then rows
/// `t, dof0, dof1, …` of finite numbers with strictly increasing `t`. Blank lines and
/// lines starting with `#` are skipped. Errors name the file and line.
pub fn read_csv(path: &Path) -> Result<Trajectory, DbError> {
    let text = std::fs::read_to_string(path).map_err(|error| DbError::Io { path: path.into(), error })?;
    parse_csv(&text, path)
}

/// Parses a demonstration CSV's text (see [`read_csv`]); errors name `path` and the line.
pub fn parse_csv(text: &str, path: &Path) -> Result<Trajectory, DbError> {
    let err = |line: usize, reason: String| DbError::Csv { path: path.into(), line, reason };
    // Spreadsheets write a byte-order mark and quote fields: both are accepted.
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let fields_of = |l: &str| -> Vec<String> { l.split(',').map(|f| unquote(f.trim()).to_string()).collect() };
    let mut lines =
        text.lines().enumerate().map(|(i, l)| (i + 1, l.trim())).filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
    let (hline, header) = lines.next().ok_or_else(|| err(1, "empty file: expected a header `t, dof0, …`".into()))?;
    let cols = fields_of(header);
    if cols[0] != "t" || cols.len() < 2 {
        return Err(err(
            hline,
            format!(
                "header must be `t, dof0, dof1, …` (comma-separated, first column `t`; fields may be double-quoted), got `{header}`"
            ),
        ));
    }
    let dofs = cols.len() - 1;
    let (mut times, mut pos) = (Vec::new(), Vec::new());
    for (line, l) in lines {
        let fields = fields_of(l);
        if fields.len() != cols.len() {
            return Err(err(line, format!("{} columns, the header has {}", fields.len(), cols.len())));
        }
        for (c, field) in fields.iter().enumerate() {
            let v: f64 =
                field.parse().map_err(|_| err(line, format!("column `{}`: `{field}` is not a number", cols[c])))?;
            if !v.is_finite() {
                return Err(err(line, format!("column `{}`: {field} is not finite", cols[c])));
            }
            if c == 0 {
                if let Some(&prev) = times.last()
                    && v <= prev
                {
                    return Err(err(line, format!("time {v} s does not increase (previous {prev} s)")));
                }
                times.push(v);
            } else {
                pos.push(v);
            }
        }
    }
    if times.len() < 3 {
        return Err(err(hline, format!("{} data rows; a demonstration needs at least 3", times.len())));
    }
    Trajectory::new(times, dofs, pos).map_err(|e| err(hline, e.to_string()))
}

/// A field without its surrounding double quotes, if it has them.
fn unquote(f: &str) -> &str {
    f.strip_prefix('"').and_then(|f| f.strip_suffix('"')).unwrap_or(f)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_from_a_spreadsheet_with_a_byte_order_mark_and_quotes_is_read() {
        let text = "\u{feff}\"t\",\"dof0\", \"dof1\"\n0,0,1\n0.5,\"0.5\",1\n1,1,1\n";
        let t = parse_csv(text, Path::new("sheet.csv")).unwrap();
        assert_eq!((t.len(), t.dofs()), (3, 2));
        let e = parse_csv("time,a\n0,1\n", Path::new("x.csv")).unwrap_err().to_string();
        assert!(e.contains("first column `t`") && e.contains("double-quoted"), "{e}");
    }
}
