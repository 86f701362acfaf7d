//! Hardening, third pass (rows 40–46 of RELIABILITY.md): recordings from a hostile local user
//! or a careless operator. `reblend replay` of a damaged file is an error (exit 1), never a
//! panic (101); `--csv` never writes over the recording through a hard link; a file cut short
//! says so; devices are refused; log times are wall-clock; a cut file recovers into a complete
//! MCAP; `record`'s `--instance` goes before or after the verb.

use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use crate::util::{Daemon, TempDir, model_file, reblend, stderr, stdout, wait_for};
use reblend_client as client;

fn cli(dir: &Path, args: &[&str]) -> Output {
    reblend(dir, args, Duration::from_secs(60))
}

fn text(o: &Output) -> String {
    format!("{}{}", stdout(o), stderr(o))
}

/// A daemon with the stand-in model that recorded `ms` of a run to `run.mcap` in its
/// directory (finished), and the wall-clock time the recording began.
struct Run {
    d: Daemon,
    _models: TempDir,
    file: PathBuf,
    began_ns: u64,
}

fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).unwrap().as_nanos() as u64
}

fn record_run(tag: &str, ms: u64, stop: bool) -> Run {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let d = Daemon::start(tag, "", &["--model", model.to_str().unwrap()]);
    let file = d.dir.join("run.mcap");
    let c = client::Daemon::connect(&d.instance).unwrap();
    let mut env = c.env_publisher().unwrap();
    env.send(&[0.7, 0.55]).unwrap();
    wait_for(&d, "q", Duration::from_secs(5), |s| s.env_applied >= 1);
    let began_ns = now_ns();
    c.record_start(&file).unwrap();
    c.start().unwrap();
    std::thread::sleep(Duration::from_millis(ms));
    if stop {
        c.record_stop().unwrap();
    }
    Run { d, _models: models, file, began_ns }
}

/// The offsets and opcodes of a file's top-level records (up to its data end).
fn records(b: &[u8]) -> Vec<(usize, u8, u64)> {
    let mut out = Vec::new();
    let mut pos = 8;
    while pos + 9 <= b.len() {
        let len = u64::from_le_bytes(b[pos + 1..pos + 9].try_into().unwrap());
        out.push((pos, b[pos], len));
        if b[pos] == 0x0F || len > (b.len() - pos) as u64 {
            break;
        }
        pos += 9 + len as usize;
    }
    out
}

fn crc32(data: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in data {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
        }
    }
    !c
}

/// The recording with its session message rewritten by `f` (a valid MCAP otherwise).
fn with_session(bytes: &[u8], f: impl Fn(&mut serde_json::Value)) -> Vec<u8> {
    let mut out = Cursor::new(Vec::new());
    {
        let mut w = mcap::Writer::new(&mut out).unwrap();
        for m in mcap::MessageStream::new(bytes).unwrap() {
            let mut m = m.unwrap();
            if m.channel.topic == "/reblend/session" {
                let mut v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
                f(&mut v);
                m.data = v.to_string().into_bytes().into();
            }
            w.write(&m).unwrap();
        }
        w.finish().unwrap();
    }
    out.into_inner()
}

/// Row 40: mutated recordings (a record length near 2^64 at the top level and inside a chunk
/// whose CRC is made to match, vel_max < 0, acc_max = 0, 100 DoF) → exit 1 with the reason,
/// never 101. Before: mcap 0.26 wrapped the length and f64::clamp panicked (exit 101).
#[test]
fn record_mutated_recordings_are_refused_with_exit_1_never_a_panic() {
    let run = record_run("rec-mutated", 1200, true);
    let bytes = std::fs::read(&run.file).unwrap();
    let mut cases: Vec<(String, Vec<u8>, &str)> = Vec::new();
    let chunks: Vec<_> = records(&bytes).into_iter().filter(|r| r.1 == 0x06).collect();
    assert!(chunks.len() >= 3, "{} chunks", chunks.len());
    for (k, &(pos, _, _)) in chunks.iter().enumerate() {
        // The chunk's own length.
        let mut b = bytes.clone();
        b[pos + 1..pos + 9].copy_from_slice(&(u64::MAX - 7).to_le_bytes());
        cases.push((format!("chunk {k}'s length 2^64 - 8"), b, "damaged"));
        // Its first record's length, the CRC made to match (so only the length is wrong).
        let mut b = bytes.clone();
        let body = pos + 9;
        let comp = u32::from_le_bytes(b[body + 28..body + 32].try_into().unwrap()) as usize;
        let rl_at = body + 32 + comp;
        let rl = u64::from_le_bytes(b[rl_at..rl_at + 8].try_into().unwrap()) as usize;
        let recs = rl_at + 8;
        b[recs + 1..recs + 9].copy_from_slice(&(u64::MAX - 20).to_le_bytes());
        let crc = crc32(&b[recs..recs + rl]);
        b[body + 24..body + 28].copy_from_slice(&crc.to_le_bytes());
        cases.push((format!("chunk {k}'s first record's length 2^64 - 21"), b, "damaged"));
    }
    // The header's and a message index's length 2^64 - 1: mcap 0.26 panicked on these.
    for op in [0x01, 0x07] {
        let &(pos, ..) = records(&bytes).iter().find(|r| r.1 == op).unwrap();
        let mut b = bytes.clone();
        b[pos + 1..pos + 9].copy_from_slice(&u64::MAX.to_le_bytes());
        cases.push((format!("record {op:#04x}'s length 2^64 - 1"), b, "damaged"));
    }
    cases.push((
        "vel_max[0] = -1".into(),
        with_session(&bytes, |v| v["limits"]["vel_max"][0] = (-1.0).into()),
        "vel_max[0]",
    ));
    cases.push((
        "acc_max[6] = 0".into(),
        with_session(&bytes, |v| v["limits"]["acc_max"][6] = 0.0.into()),
        "acc_max[6]",
    ));
    cases.push(("dofs = 100".into(), with_session(&bytes, |v| v["dofs"] = 100.into()), "dofs"));
    let dir = TempDir::new("rec-mutated-files");
    for (k, (what, b, says)) in cases.iter().enumerate() {
        let path = dir.join(&format!("m{k}.mcap"));
        std::fs::write(&path, b).unwrap();
        let o = cli(dir.path(), &["replay", path.to_str().unwrap()]);
        let t = text(&o);
        assert_eq!(o.status.code(), Some(1), "{what}: {t}");
        assert!(stderr(&o).contains(says) && !t.contains("panicked"), "{what}: {t}");
    }
    println!("{} mutated recordings, each refused with exit 1", cases.len());
}

/// Row 42: `replay R --csv L` where L is a hard link of R is refused (it truncated R and
/// exited 0: only the same path and symbolic links were refused).
#[test]
fn record_replay_csv_onto_a_hard_link_of_the_recording_is_refused() {
    let run = record_run("rec-hardlink", 300, true);
    let before = std::fs::read(&run.file).unwrap();
    let link = run.d.dir.join("link.mcap");
    std::fs::hard_link(&run.file, &link).unwrap();
    let sym = run.d.dir.join("sym.mcap");
    std::os::unix::fs::symlink(&run.file, &sym).unwrap();
    for target in [&link, &sym, &run.file] {
        let o = cli(run.d.dir.path(), &["replay", run.file.to_str().unwrap(), "--csv", target.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(1), "{}: {}", target.display(), text(&o));
        assert!(stderr(&o).contains("is the recording itself"), "{}", text(&o));
    }
    assert_eq!(std::fs::read(&run.file).unwrap(), before, "the recording is untouched");
    let o = cli(run.d.dir.path(), &["replay", link.to_str().unwrap(), "--compare"]);
    assert!(o.status.success() && stdout(&o).contains("bit for bit"), "{}", text(&o));
}

/// Row 43: a recording cut at any byte (a full disk, a kill) replays what it holds, saying it
/// is cut short, or — cut inside its first chunks, before the session message — fails
/// saying it is cut short and how much it holds. Before: "Chunk ended in the middle of a
/// record" for a cut first chunk.
#[test]
fn record_a_recording_cut_at_any_offset_says_it_is_cut_short() {
    let run = record_run("rec-cut", 1500, true);
    let bytes = std::fs::read(&run.file).unwrap();
    let recs = records(&bytes);
    let data_end = recs.iter().find(|r| r.1 == 0x0F).map(|r| r.0).unwrap();
    let chunks: Vec<usize> = recs.iter().filter(|r| r.1 == 0x06).map(|r| r.0).collect();
    let mut offsets = vec![4, 20, chunks[0] + 30, chunks[0] + 200, chunks[1] + 60, chunks[1] + 400];
    offsets.extend([1, 2, 3, 5, 7].map(|k| chunks[2] + (data_end - chunks[2]) * k / 8));
    offsets.push(data_end);
    let dir = TempDir::new("rec-cut-files");
    let (mut replayed, mut refused) = (0, 0);
    for at in offsets {
        let path = dir.join(&format!("cut{at}.mcap"));
        std::fs::write(&path, &bytes[..at]).unwrap();
        let o = cli(dir.path(), &["replay", path.to_str().unwrap()]);
        let t = text(&o);
        assert!(!t.contains("panicked"), "cut at {at}: {t}");
        match o.status.code() {
            Some(0) => {
                assert!(stdout(&o).contains("cut short"), "cut at {at}: {t}");
                replayed += 1;
            }
            Some(1) => {
                assert!(at < chunks[2], "cut at {at}, after the session's chunk, is refused: {t}");
                assert!(stderr(&o).contains("cut short") && stderr(&o).contains("bytes"), "cut at {at}: {t}");
                refused += 1;
            }
            c => panic!("cut at {at}: exit {c:?}: {t}"),
        }
    }
    println!("{replayed} cuts replayed what they hold, {refused} (before the session) refused saying so");
    assert!(replayed >= 6 && refused >= 3, "{replayed} {refused}");
}

/// Row 44: `reblend replay /dev/zero` and `reblend state --from /dev/zero` are refused at
/// once (they read without bound: 1 GB in 0.45 s); files over the caps are refused unread.
#[test]
fn record_replay_and_state_from_refuse_devices_and_oversized_files() {
    let dir = TempDir::new("rec-devzero");
    for args in [&["replay", "/dev/zero"][..], &["state", "--from", "/dev/zero", "--instance", "nobody-devzero"]] {
        let t0 = std::time::Instant::now();
        let o = reblend(dir.path(), args, Duration::from_secs(10));
        assert_eq!(o.status.code(), Some(1), "{args:?}: {}", text(&o));
        assert!(stderr(&o).contains("not a regular file"), "{args:?}: {}", text(&o));
        assert!(t0.elapsed() < Duration::from_secs(5), "{args:?}: {:?}", t0.elapsed());
    }
    // Sparse files just over the caps: refused by their size, not read.
    let big = dir.join("big.mcap");
    std::fs::File::create(&big).unwrap().set_len((4 << 30) + 1).unwrap();
    let o = reblend(dir.path(), &["replay", big.to_str().unwrap()], Duration::from_secs(10));
    assert!(o.status.code() == Some(1) && stderr(&o).contains("GiB"), "{}", text(&o));
    let csv = dir.join("big.csv");
    std::fs::File::create(&csv).unwrap().set_len((64 << 20) + 1).unwrap();
    let o = reblend(
        dir.path(),
        &["state", "--from", csv.to_str().unwrap(), "--instance", "nobody-devzero"],
        Duration::from_secs(10),
    );
    assert!(o.status.code() == Some(1) && stderr(&o).contains("64 MiB"), "{}", text(&o));
}

/// Row 45: log times are wall-clock nanoseconds (they began at 0: Foxglove showed 1970), and
/// a recording cut short by kill -9 — which the MCAP libraries' summary reader cannot open —
/// becomes with `reblend record recover IN OUT` a complete MCAP that it opens, and that
/// replays exactly as IN does.
#[test]
fn record_log_times_are_wall_clock_and_a_killed_recording_recovers_into_a_complete_mcap() {
    let mut run = record_run("rec-recover", 2500, false);
    let st = run.d.signal_and_wait("-KILL", Duration::from_secs(10));
    assert!(!st.success());
    let cut = std::fs::read(&run.file).unwrap();
    assert!(!matches!(mcap::Summary::read(&cut), Ok(Some(_))), "the cut file has no summary for the standard reader");
    let out = run.d.dir.join("recovered.mcap");
    let (inp, outp) = (run.file.to_str().unwrap(), out.to_str().unwrap());
    let o = cli(run.d.dir.path(), &["record", "recover", inp, outp]);
    assert!(o.status.success(), "{}", text(&o));
    // Never over an existing file.
    let o2 = cli(run.d.dir.path(), &["record", "recover", inp, outp]);
    assert_eq!(o2.status.code(), Some(1), "{}", text(&o2));
    let bytes = std::fs::read(&out).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    let stats = summary.stats.clone().expect("statistics");
    let mut times = Vec::new();
    for index in &summary.chunk_indexes {
        for m in summary.stream_chunk(&bytes, index).unwrap() {
            times.push(m.unwrap().log_time);
        }
    }
    assert_eq!(times.len() as u64, stats.message_count);
    let rec = reblend_record::read(&cut).unwrap();
    assert_eq!(stats.message_count, rec.counts.0.iter().sum::<u64>());
    // Wall-clock: from when the recording began, within a few seconds.
    let first = *times.iter().min().unwrap();
    assert!(first.abs_diff(run.began_ns) < 5_000_000_000, "first log time {first}, began {}", run.began_ns);
    assert!(times.windows(2).all(|w| w[0] <= w[1]), "log times in order");
    println!("{} messages recovered; first log time {first} ns (began at {} ns)", times.len(), run.began_ns);
    // The same replay: IN (cut) and OUT write the same setpoints, bit for bit.
    let (a, b) = (run.d.dir.join("in.csv"), run.d.dir.join("out.csv"));
    for (f, csv) in [(inp, &a), (outp, &b)] {
        let o = cli(run.d.dir.path(), &["replay", f, "--csv", csv.to_str().unwrap(), "--compare"]);
        assert!(o.status.success() && stdout(&o).contains("bit for bit"), "{f}: {}", text(&o));
    }
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    assert!(std::fs::read_to_string(&a).unwrap().lines().count() > 100);
}

/// Row 46: `reblend record --instance X start F` (refused: "unexpected argument") and
/// `reblend record start F --instance X` both work, as do both orders for stop.
#[test]
fn record_instance_is_accepted_before_and_after_the_verb() {
    let d = Daemon::start("rec-instance", "", &[]);
    let (f1, f2) = (d.dir.join("a.mcap"), d.dir.join("b.mcap"));
    let i = d.instance.as_str();
    for args in [
        vec!["record", "--instance", i, "start", f1.to_str().unwrap()],
        vec!["record", "stop", "--instance", i],
        vec!["record", "start", f2.to_str().unwrap(), "--instance", i],
        vec!["record", "--instance", i, "stop"],
    ] {
        let o = cli(d.dir.path(), &args);
        assert!(o.status.success(), "{args:?}: {}", text(&o));
    }
    assert!(f1.is_file() && f2.is_file());
    // The instance is the one given: another is not found (not a usage error, exit 2).
    let o = cli(d.dir.path(), &["record", "--instance", "rec-no-such-instance", "stop"]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
}
