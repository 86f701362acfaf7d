//! Any text as lwr-sim's TOML configuration.
#![no_main]

#[allow(dead_code)]
#[path = "../../clients/lwr_sim/config.rs"]
mod config;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = config::from_toml(text);
    }
});
