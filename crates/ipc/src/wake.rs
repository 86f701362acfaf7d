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

/// An iceoryx2 event listener to sleep on: its descriptor can be `ppoll`ed beside others,
/// and one wait takes every notification pending. Allocation-free after creation.
pub struct EventListener(iceoryx2::port::listener::Listener<Iox>);

impl EventListener {
    /// Wraps `listener`.
    pub fn new(listener: iceoryx2::port::listener::Listener<Iox>) -> Self {
        Self(listener)
    }

    /// Sleeps until notified or `timeout_ns` passes, then takes what is pending; true if
    /// notified.
    pub fn wait(&self, timeout_ns: u64) -> bool {
        let woke = reblend_sys::wait_readable(self.fd(), timeout_ns);
        if woke {
            self.clear();
        }
        woke
    }

    /// The descriptor, to `ppoll` with others. Valid while `self` lives.
    pub fn fd(&self) -> std::os::fd::RawFd {
        // SAFETY: the listener owns the descriptor for as long as `self` lives; callers
        // only poll it, never close it.
        unsafe { self.0.file_descriptor().native_handle() }
    }

    /// Takes the pending notifications; false if iceoryx2 failed to.
    pub fn clear(&self) -> bool {
        self.0.try_wait(|_| {}).is_ok()
    }
}

/// The daemon's side of a wake-up event.
pub struct WakeListener(EventListener);

impl WakeListener {
    /// Opens or creates event `name` and listens on it.
    pub fn open(node: &Node<Iox>, name: &str) -> Result<Self, String> {
        let listener = wake_service(node, name, Open::OrCreate)?
            .listener_builder()
            .create()
            .map_err(|e| format!("{name}: listener: {e:?}"))?;
        Ok(Self(EventListener::new(listener)))
    }

    /// Sleeps until a client's wake-up or `timeout`, then clears what is pending.
    pub fn wait(&self, timeout: std::time::Duration) {
        self.0.wait(timeout.as_nanos() as u64);
    }

    /// [`WakeListener::wait`], woken as well when `fd` is readable (the stop socket).
    pub fn wait_or_readable(&self, fd: std::os::fd::RawFd, timeout: std::time::Duration) {
        let [event, _] = reblend_sys::poll_readable([self.0.fd(), fd], timeout.as_nanos() as u64);
        if event != 0 {
            self.0.clear();
        }
    }
}

/// The daemon's side of the env-taken event ([`super::ServiceNames::env_taken`]): notified
/// after the env thread handed updates to the control loop. Best effort: without it (no
/// free notifier) a waiting client times out and goes on.
pub struct TakenNotifier(Option<iceoryx2::port::notifier::Notifier<Iox>>);

impl TakenNotifier {
    /// Opens or creates event `name` and a notifier on it, or a no-op one (the error said).
    pub fn open(node: &Node<Iox>, name: &str) -> (Self, Option<String>) {
        match super::services::taken_service(node, name, Open::OrCreate)
            .and_then(|s| s.notifier_builder().create().map_err(|e| format!("{name}: notifier: {e:?}")))
        {
            Ok(n) => (Self(Some(n)), None),
            Err(e) => (Self(None), Some(e)),
        }
    }

    /// Tells the listeners (errors ignored: they time out).
    pub fn notify(&self) {
        if let Some(n) = &self.0 {
            let _ = n.notify();
        }
    }
}

/// A client's side of the env-taken event: [`clear`](Self::clear) before publishing,
/// [`wait`](Self::wait) after, and the update is in the control loop's hands when it
/// returns true (applied at the loop's next tick, unless a newer one supersedes it).
/// With more than one client publishing, a notification may be another client's.
pub struct TakenListener(EventListener);

impl TakenListener {
    /// Listens on the daemon's event `name`; fails if the daemon has not created it.
    pub fn open(node: &Node<Iox>, name: &str) -> Result<Self, String> {
        let listener = super::services::taken_service(node, name, Open::Existing)?
            .listener_builder()
            .create()
            .map_err(|e| format!("{name}: listener: {e:?}"))?;
        Ok(Self(EventListener::new(listener)))
    }

    /// Forgets notifications pending (of updates taken before).
    pub fn clear(&self) {
        self.0.clear();
    }

    /// Sleeps until the daemon takes an update or `timeout` passes; true if it did.
    pub fn wait(&self, timeout: std::time::Duration) -> bool {
        self.0.wait(timeout.as_nanos().min(u128::from(u64::MAX)) as u64)
    }
}
