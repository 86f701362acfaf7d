//! Wake-up events beside the env and command services: a client notifies after it
//! publishes or sends, so the daemon's threads sleep until there is work.

use iceoryx2::prelude::*;

use super::services::{Iox, Open, wake_service};

/// A client's side of a wake-up event: after publishing env updates or sending a request,
/// [`Waker::wake`] lets the daemon's thread sleep until there is work instead of polling.
/// Best effort: without the event (an older daemon, or no free notifier) the daemon still
/// finds the work at its next fallback poll.
pub struct Waker(Option<iceoryx2::port::notifier::Notifier<Iox>>);

impl Waker {
    /// The notifier of event `name` (see [`super::ServiceNames`]), or a no-op one.
    pub fn open(node: &Node<Iox>, name: &str) -> Self {
        Self(wake_service(node, name, Open::Existing).ok().and_then(|s| s.notifier_builder().create().ok()))
    }

    /// Wakes the daemon's thread (errors ignored: it polls as a fallback).
    pub fn wake(&self) {
        if let Some(n) = &self.0 {
            let _ = n.notify();
        }
    }

    /// True if the event is connected (the daemon will wake at once).
    pub fn is_live(&self) -> bool {
        self.0.is_some()
    }
}

/// The daemon's side of a wake-up event.
pub struct WakeListener {
    listener: iceoryx2::port::listener::Listener<Iox>,
}

impl WakeListener {
    /// Opens or creates event `name` and listens on it.
    pub fn open(node: &Node<Iox>, name: &str) -> Result<Self, String> {
        let listener = wake_service(node, name, Open::OrCreate)?
            .listener_builder()
            .create()
            .map_err(|e| format!("{name}: listener: {e:?}"))?;
        Ok(Self { listener })
    }

    /// Sleeps until a client's wake-up or `timeout`, then clears what is pending.
    pub fn wait(&self, timeout: std::time::Duration) {
        // SAFETY: the listener owns the descriptor for its lifetime, which spans this call.
        let fd = unsafe { self.listener.file_descriptor().native_handle() };
        if crate::sys::wait_readable(fd, timeout.as_nanos() as u64) {
            let _ = self.listener.try_wait(|_| {});
        }
    }
}
