//! Any bytes as FRI measurement/command datagrams and as the iceoryx2 frame payload.
#![no_main]

use libfuzzer_sys::fuzz_target;
use reblend_ipc::FriFrame;
use reblend_lwr::fri::{Cmd, Msr};

/// `data` zero-padded or cut to `N` bytes: the decoders check the size first, so exact-size
/// frames reach the field checks.
fn sized<const N: usize>(data: &[u8]) -> [u8; N] {
    let mut b = [0u8; N];
    let n = data.len().min(N);
    b[..n].copy_from_slice(&data[..n]);
    b
}

fuzz_target!(|data: &[u8]| {
    let _ = Msr::decode(data);
    let _ = Cmd::decode(data);
    let _ = Msr::decode(&sized::<{ reblend_lwr::fri::MSR_SIZE }>(data));
    let _ = Cmd::decode(&sized::<{ reblend_lwr::fri::CMD_SIZE }>(data));
    if data.len() >= 8 {
        let mut f = FriFrame::new(&data[8..]);
        f.schema = u32::from_le_bytes(data[0..4].try_into().unwrap());
        f.len = u32::from_le_bytes(data[4..8].try_into().unwrap());
        if let Ok(bytes) = f.frame() {
            if let Ok(m) = Msr::decode(bytes) {
                let mut out = [0u8; reblend_lwr::fri::MSR_SIZE];
                m.encode(&mut out);
            }
            let _ = Cmd::decode(bytes);
        }
    }
});
