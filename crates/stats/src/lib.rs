//! Latency statistics for every process: the one histogram shape, a named set of them
//! (each raw and, where asked, corrected for coordinated omission), and the `.hgrm` writer.
//! Used by reblendd's statistics thread, lwr-sim and the latency harness; never on the RT
//! thread (recording happens on a statistics thread fed by a ring).
#![deny(missing_docs)]

pub mod hgrm;

use std::path::{Path, PathBuf};

use hdrhistogram::Histogram;

/// Highest value a latency histogram holds \[ns\]: 10 s (larger values saturate).
pub const MAX_NS: u64 = 10_000_000_000;

/// A latency histogram \[ns\]: 1 ns to [`MAX_NS`], 3 significant digits, never resized.
pub fn histogram() -> Histogram<u64> {
    // The bounds are constants that hdrhistogram accepts (1 ≤ low, 2·low ≤ high, sigfig ≤ 5).
    Histogram::new_with_bounds(1, MAX_NS, 3).expect("constant histogram bounds are valid")
}

/// One measured quantity of a [`HistogramSet`].
struct Entry {
    name: &'static str,
    raw: Histogram<u64>,
    /// Corrected for coordinated omission at the set's interval (HdrHistogram's
    /// `recordValueWithExpectedInterval`): a sample longer than the interval also stands
    /// for the samples its delay kept from being taken.
    corrected: Option<Histogram<u64>>,
}

/// Named latency histograms \[ns\], written as `NAME.hgrm` (and `NAME_corrected.hgrm`)
/// with values in µs, each with its lossless `.counts` twin in ns.
pub struct HistogramSet {
    entries: Vec<Entry>,
    interval_ns: u64,
}

impl HistogramSet {
    /// One entry per `(name, corrected)`; corrected ones use the expected `interval_ns`
    /// (the loop's period).
    pub fn new(interval_ns: u64, entries: &[(&'static str, bool)]) -> Self {
        let entries = entries
            .iter()
            .map(|&(name, corrected)| Entry { name, raw: histogram(), corrected: corrected.then(histogram) })
            .collect();
        Self { entries, interval_ns: interval_ns.max(1) }
    }

    /// Records `ns` (at least 1; beyond [`MAX_NS`] saturates) into entry `index`.
    pub fn record(&mut self, index: usize, ns: u64) {
        let Some(e) = self.entries.get_mut(index) else { return };
        let v = ns.clamp(1, MAX_NS);
        e.raw.saturating_record(v);
        if let Some(c) = &mut e.corrected {
            let _ = c.record_correct(v, self.interval_ns);
        }
    }

    /// The raw histogram of entry `name`.
    pub fn get(&self, name: &str) -> Option<&Histogram<u64>> {
        self.entries.iter().find(|e| e.name == name).map(|e| &e.raw)
    }

    /// Empties every histogram: a new measurement window.
    pub fn reset(&mut self) {
        for e in &mut self.entries {
            e.raw.reset();
            if let Some(c) = &mut e.corrected {
                c.reset();
            }
        }
    }

    /// Every histogram by file stem: `NAME` and `NAME_corrected`.
    pub fn named(&self) -> Vec<(String, &Histogram<u64>)> {
        let mut out = Vec::new();
        for e in &self.entries {
            out.push((e.name.to_string(), &e.raw));
            if let Some(c) = &e.corrected {
                out.push((format!("{}_corrected", e.name), c));
            }
        }
        out
    }

    /// Writes every histogram into `dir` (created if missing, see [`prepare_dir`]) as
    /// `.hgrm` in µs, and beside each its lossless [`counts_text`] (`.counts`), each file
    /// atomically ([`write_histogram`]). Refuses a directory [`check_dir`] refuses, checked
    /// again at each write. Returns the `.hgrm` paths written.
    pub fn write(&self, dir: &Path) -> Result<Vec<PathBuf>, String> {
        prepare_dir(dir)?;
        self.named().into_iter().map(|(name, h)| write_histogram(dir, &name, h)).collect()
    }
}

/// Creates `dir` if missing (mode 0755, less the umask) and checks it with [`check_dir`]:
/// what a process calls at start, so that a directory it would refuse stops it there.
pub fn prepare_dir(dir: &Path) -> Result<(), String> {
    use std::os::unix::fs::DirBuilderExt;
    std::fs::DirBuilder::new()
        .recursive(true)
        .mode(0o755)
        .create(dir)
        .map_err(|e| format!("creating stats directory {}: {e}", dir.display()))?;
    check_dir(dir)?;
    // Writable? Probed the way the files are written (a fresh name, O_EXCL, no link).
    let (probe, _) = create_temporary(dir, "reblend-write-test")
        .map_err(|e| format!("stats directory {} is not writable: {e}", dir.display()))?;
    let _ = std::fs::remove_file(probe);
    Ok(())
}

/// The statistics directory policy: `dir` must be a directory owned by this process's
/// effective user, and writable by no one else unless it has the sticky bit (as /tmp, or
/// a tmpfs mounted there: others can add names but not rename or remove ours, and the
/// writer creates only fresh names, never following a link); if `dir` is a symbolic link,
/// the link must be this user's too. Otherwise another local user could plant or swap
/// files in it, and a root process would write where they chose. The error names the
/// directory, its owner and its mode.
pub fn check_dir(dir: &Path) -> Result<(), String> {
    use std::os::unix::fs::MetadataExt;
    // SAFETY: geteuid has no preconditions and cannot fail.
    let euid = unsafe { libc::geteuid() };
    let refuse = |why: String| {
        Err(format!(
            "refusing stats directory {}: {why}; statistics go only into a directory of user {euid} that no one \
             else can write (e.g. mkdir -m 755 a fresh one, or --stats-dir \"\" for none)",
            dir.display()
        ))
    };
    let link = std::fs::symlink_metadata(dir).map_err(|e| format!("stats directory {}: {e}", dir.display()))?;
    if link.file_type().is_symlink() && link.uid() != euid {
        return refuse(format!("it is a symbolic link owned by user {}", link.uid()));
    }
    let m = std::fs::metadata(dir).map_err(|e| format!("stats directory {}: {e}", dir.display()))?;
    if !m.is_dir() {
        return refuse("it is not a directory".into());
    }
    if m.uid() != euid {
        return refuse(format!("it is owned by user {}, not by this process's user", m.uid()));
    }
    if m.mode() & 0o022 != 0 && m.mode() & 0o1000 == 0 {
        return refuse(format!(
            "it is owned by user {} but mode {:04o} lets group or others write in it, without the sticky bit",
            m.uid(),
            m.mode() & 0o7777
        ));
    }
    Ok(())
}

/// Temporary files made so far by this process (a part of each temporary name).
static TEMPORARIES: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// Writes `h` into `dir` as `NAME.hgrm` (µs) and `NAME.counts` (ns, lossless), each
/// atomically: written into a fresh temporary file, then renamed over the old one. The
/// temporary is created new (`O_CREAT | O_EXCL | O_NOFOLLOW`, mode 0644), so that nothing
/// planted in `dir` is followed or truncated, under a name no one can plant beforehand
/// (process id, a counter and the clock's nanoseconds). `dir` is checked with
/// [`check_dir`] first. Returns the `.hgrm` path.
pub fn write_histogram(dir: &Path, name: &str, h: &Histogram<u64>) -> Result<PathBuf, String> {
    check_dir(dir)?;
    let put = |ext: &str, text: String| -> Result<PathBuf, String> {
        let path = dir.join(format!("{name}.{ext}"));
        let (tmp, file) = create_temporary(dir, &format!("{name}.{ext}"))
            .map_err(|e| format!("writing {}: creating its temporary file: {e}", path.display()))?;
        let written = (|| -> std::io::Result<()> {
            let mut file = file;
            std::io::Write::write_all(&mut file, text.as_bytes())?;
            drop(file);
            std::fs::rename(&tmp, &path)
        })();
        if let Err(e) = written {
            let _ = std::fs::remove_file(&tmp);
            return Err(format!("writing {}: {e}", path.display()));
        }
        Ok(path)
    };
    put("counts", counts_text(h))?;
    put("hgrm", hgrm::percentile_distribution(h, 1000.0, 5))
}

/// A new file `.STEM.PID.N.NANOS.tmp` in `dir`, opened for writing: created exclusively,
/// never through a symbolic link, mode 0644 (less the umask). Tries a few names if one
/// exists.
fn create_temporary(dir: &Path, stem: &str) -> std::io::Result<(PathBuf, std::fs::File)> {
    use std::os::unix::fs::OpenOptionsExt;
    let mut last = None;
    for _ in 0..8 {
        let n = TEMPORARIES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos());
        let tmp = dir.join(format!(".{stem}.{}.{n}.{nanos:x}.tmp", std::process::id()));
        match std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o644)
            .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
            .open(&tmp)
        {
            Ok(f) => return Ok((tmp, f)),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => last = Some(e),
            Err(e) => return Err(e),
        }
    }
    Err(last.unwrap_or_else(|| std::io::Error::other("no temporary name")))
}

const COUNTS_HEADER: &str = "# reblend histogram counts: value_ns count";

/// Every recorded bucket of `h` as a `value_ns count` line (the bucket's highest value):
/// unlike the `.hgrm` percentiles, lossless, so that windows measured apart can be added
/// into one histogram ([`add_counts`]).
pub fn counts_text(h: &Histogram<u64>) -> String {
    let mut s = format!("{COUNTS_HEADER} (one line per recorded bucket, {} samples)\n", h.len());
    for v in h.iter_recorded() {
        s.push_str(&format!("{} {}\n", v.value_iterated_to(), v.count_at_value()));
    }
    s
}

/// Adds the buckets of a [`counts_text`] into `into` (a [`histogram`]). Refuses a text
/// without the header, a line that is not two whole numbers, or a value outside the
/// histogram's range (1 ns to the top of [`MAX_NS`]'s bucket), naming the line.
pub fn add_counts(into: &mut Histogram<u64>, text: &str) -> Result<(), String> {
    let mut lines = text.lines().enumerate();
    if !lines.next().is_some_and(|(_, l)| l.starts_with(COUNTS_HEADER)) {
        return Err(format!("not a histogram counts file (its first line is not {COUNTS_HEADER:?})"));
    }
    for (i, line) in lines {
        let bad = || format!("line {}: expected `value_ns count`, got {line:?}", i + 1);
        let mut f = line.split_whitespace();
        let (Some(v), Some(n), None) = (f.next(), f.next(), f.next()) else { return Err(bad()) };
        let (v, n) = (v.parse::<u64>().map_err(|_| bad())?, n.parse::<u64>().map_err(|_| bad())?);
        let top = into.highest_equivalent(MAX_NS);
        if !(1..=top).contains(&v) {
            return Err(format!("line {}: value {v} ns is outside 1..={top}", i + 1));
        }
        into.saturating_record_n(v, n);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_set_records_corrects_resets_and_writes_each_file() {
        let mut s = HistogramSet::new(1_000_000, &[("wake", true), ("jitter", false)]);
        s.record(0, 3_500_000); // 3.5 periods: the corrected twin also stands for 2.5 and 1.5
        s.record(1, 0); // clamped to 1 ns, not dropped
        s.record(7, 5); // no such entry: ignored
        let names: Vec<String> = s.named().into_iter().map(|(n, _)| n).collect();
        assert_eq!(names, ["wake", "wake_corrected", "jitter"]);
        let n: Vec<u64> = s.named().iter().map(|(_, h)| h.len()).collect();
        assert_eq!(n, [1, 3, 1]);
        let dir = std::env::temp_dir().join(format!("reblend-stats-{}", std::process::id()));
        let files = s.write(&dir).unwrap();
        assert_eq!(files.len(), 3);
        assert!(std::fs::read_to_string(&files[0]).unwrap().contains("#[Max"));
        let mut back = histogram();
        add_counts(&mut back, &std::fs::read_to_string(dir.join("wake_corrected.counts")).unwrap()).unwrap();
        let named = s.named();
        assert_eq!(&back, named.iter().find(|(n, _)| n == "wake_corrected").unwrap().1);
        s.reset();
        assert!(s.named().iter().all(|(_, h)| h.is_empty()));
        let _ = std::fs::remove_dir_all(dir);
    }

    /// A fresh directory of this test's own, mode `mode`.
    fn fresh_dir(tag: &str, mode: u32) -> PathBuf {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("reblend-stats-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir(&dir).unwrap();
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(mode)).unwrap();
        dir
    }

    /// A symbolic link planted at any of the fixed temporary names the writer used
    /// (`.NAME.hgrm.tmp`, `.NAME.counts.tmp`) is neither followed nor truncated: its target
    /// keeps its bytes, and the files written are regular files.
    #[test]
    fn a_symlink_planted_at_a_temporary_name_is_not_followed() {
        // Sticky and world-writable, as /tmp: the policy takes it, so the writer alone
        // must not follow what is planted there.
        let dir = fresh_dir("planted", 0o1777);
        let victim = std::env::temp_dir().join(format!("reblend-stats-victim-{}", std::process::id()));
        std::fs::write(&victim, "precious\n").unwrap();
        let mut s = HistogramSet::new(1_000_000, &[("wake", true), ("jitter", false)]);
        s.record(0, 2_500_000);
        s.record(1, 40);
        for (stem, _) in s.named() {
            for ext in ["hgrm", "counts"] {
                std::os::unix::fs::symlink(&victim, dir.join(format!(".{stem}.{ext}.tmp"))).unwrap();
            }
        }
        let files = s.write(&dir).unwrap();
        assert_eq!(std::fs::read_to_string(&victim).unwrap(), "precious\n", "the link's target was written");
        for f in &files {
            assert!(std::fs::symlink_metadata(f).unwrap().file_type().is_file(), "{}", f.display());
            assert!(std::fs::read_to_string(f).unwrap().contains("#[Max"));
        }
        let left: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".tmp"))
            .collect();
        assert_eq!(left.len(), 6, "only the planted links, no temporary of ours, are left: {left:?}");
        let _ = std::fs::remove_dir_all(&dir);
        let _ = std::fs::remove_file(&victim);
    }

    /// A directory that group or others can write (without the sticky bit), or that
    /// another user owns, is refused with its name, owner and mode, and nothing is written.
    #[test]
    fn a_directory_another_user_could_write_in_is_refused() {
        for mode in [0o777, 0o775, 0o757, 0o770] {
            let dir = fresh_dir(&format!("mode{mode:o}"), mode);
            let e = HistogramSet::new(1_000_000, &[("wake", true)]).write(&dir).unwrap_err();
            assert!(e.contains(&format!("refusing stats directory {}", dir.display())), "{e}");
            assert!(e.contains(&format!("mode {mode:04o}")), "{e}");
            assert!(e.contains("owned by user"), "{e}");
            assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0, "nothing written");
            assert!(check_dir(&dir).is_err() && prepare_dir(&dir).is_err());
            let _ = std::fs::remove_dir_all(&dir);
        }
        // SAFETY: geteuid has no preconditions.
        if unsafe { libc::geteuid() } == 0 {
            let dir = fresh_dir("nobody", 0o755);
            std::os::unix::fs::chown(&dir, Some(65534), Some(65534)).unwrap();
            let e = write_histogram(&dir, "wake", &histogram()).unwrap_err();
            assert!(e.contains("owned by user 65534"), "{e}");
            assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0, "nothing written");
            let _ = std::fs::remove_dir_all(&dir);
        }
        let ok = fresh_dir("mine", 0o755);
        prepare_dir(&ok).unwrap();
        let sticky = fresh_dir("sticky", 0o1777); // as /tmp: this user's, sticky
        prepare_dir(&sticky).unwrap();
        assert_eq!(std::fs::read_dir(&sticky).unwrap().count(), 0, "the probe is removed");
        let _ = std::fs::remove_dir_all(&sticky);
        prepare_dir(&ok.join("a/b")).unwrap(); // created, 0755 less the umask
        let _ = std::fs::remove_dir_all(&ok);
    }

    /// Two windows' counts added give the histogram of both windows' samples, bucket for
    /// bucket; bad files are refused by line.
    #[test]
    fn counts_of_two_windows_add_up_to_the_histogram_of_both() {
        let (mut a, mut b, mut both) = (histogram(), histogram(), histogram());
        for (i, v) in [1u64, 999, 1_000, 12_345, 123_456_789, MAX_NS].iter().enumerate() {
            a.saturating_record_n(*v, i as u64 + 1);
            both.saturating_record_n(*v, i as u64 + 1);
        }
        for v in [7u64, 12_340, 12_350, 5_000_000] {
            b.saturating_record(v);
            both.saturating_record(v);
        }
        let mut sum = histogram();
        add_counts(&mut sum, &counts_text(&a)).unwrap();
        add_counts(&mut sum, &counts_text(&b)).unwrap();
        assert_eq!(sum, both);
        assert_eq!(sum.value_at_quantile(0.99), both.value_at_quantile(0.99));
        let empty = counts_text(&histogram());
        add_counts(&mut sum, &empty).unwrap();
        assert_eq!(sum.len(), both.len());
        let head = empty.lines().next().unwrap();
        for (text, says) in [
            ("1 2\n".to_string(), "not a histogram counts file"),
            (format!("{head}\n5 x\n"), "line 2: expected `value_ns count`"),
            (format!("{head}\n5 1 2\n"), "line 2: expected"),
            (format!("{head}\n0 1\n"), "line 2: value 0 ns is outside"),
            (format!("{head}\n20000000000 1\n"), "line 2: value 20000000000 ns is outside"),
        ] {
            let e = add_counts(&mut histogram(), &text).unwrap_err();
            assert!(e.contains(says), "{text:?}: {e}");
        }
    }
}
