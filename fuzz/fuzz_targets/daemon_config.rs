//! Any text as reblendd's TOML configuration: a valid Config or an error naming the file.
#![no_main]

use libfuzzer_sys::fuzz_target;
use reblend_config::daemon as config;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data)
        && let Err(e) = config::Config::from_toml(text, std::path::Path::new("/fuzz/reblendd.toml"))
    {
        assert!(format!("{e:#}").starts_with("config /fuzz/reblendd.toml: "));
    }
});
