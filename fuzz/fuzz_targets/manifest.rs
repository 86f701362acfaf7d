//! Any text as a demonstration manifest.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data)
        && let Ok(demos) = reblend_maths::db::parse_manifest(text, std::path::Path::new("manifest.toml"))
    {
        assert!(demos.iter().all(|(q, _)| q.iter().all(|v| v.is_finite())));
    }
});
