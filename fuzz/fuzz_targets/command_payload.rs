//! Any bytes as a command payload in shared memory: decoded or refused, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use reblend_ipc::{Command, Request};

fuzz_target!(|data: &[u8]| {
    // Zero-padded or cut to the payload's size.
    let mut bytes = vec![0u8; std::mem::size_of::<Request>()];
    let n = data.len().min(bytes.len());
    bytes[..n].copy_from_slice(&data[..n]);
    // SAFETY: Request is #[repr(C)] of integers, floats and bytes: valid for any bit pattern.
    let r: Request = unsafe { std::ptr::read_unaligned(bytes.as_ptr().cast::<Request>()) };
    match r.decode() {
        Ok(Command::SetAlphaS(a)) => assert!(a.is_finite() && a > 0.0 && a <= 1e3),
        Ok(Command::SetMetric(m)) => assert!(m.m_rows().iter().flatten().all(|v| v.is_finite())),
        Ok(_) | Err(_) => {}
    }
});
