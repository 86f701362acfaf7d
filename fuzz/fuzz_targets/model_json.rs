//! Any text as a model file; an accepted model must build its policy without a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use reblend_maths::blend::WeightFilter;
use reblend_maths::model::Model;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data)
        && let Ok(m) = Model::from_json(text, std::path::Path::new("fuzz.json"))
    {
        let _ = m.policy(None, WeightFilter::First);
    }
});
