//! Any text as a demonstration CSV.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data)
        && let Ok(t) = reblend_maths::db::parse_csv(text, std::path::Path::new("fuzz.csv"))
    {
        assert!(t.len() >= 3);
    }
});
