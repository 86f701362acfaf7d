//! The command thread's end of the RT thread's command and reply rings.

use std::sync::Arc;
use std::time::{Duration, Instant};

use reblend_rt::{RtCommand, RtReply};
use reblend_sys::EventFd;

/// The command thread's side of the RT thread's command and reply rings.
pub struct RtClient {
    pub tx: rtrb::Producer<(u64, RtCommand)>,
    pub rx: rtrb::Consumer<RtReply>,
    /// Signalled by the RT thread after it pushed replies.
    pub ready: Arc<EventFd>,
    /// The last command's sequence number.
    pub seq: u64,
}

impl RtClient {
    /// A client of the RT thread's rings.
    pub fn new(tx: rtrb::Producer<(u64, RtCommand)>, rx: rtrb::Consumer<RtReply>, ready: Arc<EventFd>) -> Self {
        Self { tx, rx, ready, seq: 0 }
    }

    /// Hands a command to the RT thread and sleeps until its reply (1 s at most). A reply
    /// to an earlier command whose caller gave up is recognised by its sequence number and
    /// dropped, never taken for this one's.
    pub fn call(&mut self, cmd: RtCommand) -> Option<RtReply> {
        self.seq += 1;
        let seq = self.seq;
        if self.tx.push((seq, cmd)).is_err() {
            return None;
        }
        let deadline = Instant::now() + Duration::from_secs(1);
        loop {
            while let Ok(r) = self.rx.pop() {
                if r.seq == seq {
                    return Some(r);
                }
            }
            let left = deadline.checked_duration_since(Instant::now())?;
            // The RT thread pushes, then signals: a reply pushed after the pops above
            // leaves the eventfd readable, so this wait cannot miss it.
            self.ready.wait(left.as_nanos() as u64);
        }
    }
}
