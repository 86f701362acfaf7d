//! Any text as lwr-sim's TOML configuration.
#![no_main]

use libfuzzer_sys::fuzz_target;
use reblend_sim::config as config;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = config::from_toml(text);
    }
});
