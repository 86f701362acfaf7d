//! The recording reader (`reblend replay`, `reblend record recover`) on arbitrary bytes: it
//! reads, replays and recovers or refuses, and never panics (mcap 0.26's reader wrapped a
//! record length near 2^64; a session with vel_max < 0 panicked in f64::clamp).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // libFuzzer's panic hook aborts, so a panic the library catches is still a finding.
    if let Ok(rec) = reblend_record::read(data) {
        let _ = reblend_record::replay(&rec);
        let mut out = std::io::Cursor::new(Vec::new());
        if reblend_record::recover(data, &mut out).is_ok() {
            // What recover writes reads back as the same recording.
            let back = reblend_record::read(out.get_ref()).expect("a recovered file reads");
            assert_eq!(back.counts, rec.counts);
            assert!(back.cut_short.is_none());
        }
    }
});
