//! A futex-based iceoryx2 event, and the iceoryx2 service type that uses it for the
//! blackboard robot link ([`BoardIpc`]).
//!
//! iceoryx2 0.10's `ipc::Service` wakes a listener with a Unix datagram: a notification is a
//! `sendto` and the wake-up a `ppoll` return plus, later, a `recvfrom` to drain it. Its other
//! shared-memory trigger, the POSIX semaphore, waits with a timeout by polling (an adaptive
//! wait: spinning, then `nanosleep` in growing steps) on the monotonic clock. This trigger
//! is a counter in the event's shared memory and the Linux futex on it:
//! - notify: increment the counter, and `FUTEX_WAKE` only if a listener sleeps on it (a
//!   peer that spins or is busy costs no syscall);
//! - wait: return as soon as the counter is non-zero, else `FUTEX_WAIT` with the time left
//!   (a relative timeout on the monotonic clock); the kernel checks the counter is still
//!   zero as it puts the thread to sleep, so a notification in between is never lost;
//! - drain: swap the counter to zero — an atomic store, no syscall.
//!
//! Everything else — the event's bit set, the notification state that skips a notify while
//! one is pending, port management, dead-node cleanup — is iceoryx2's own `EventImpl`, as
//! for its built-in triggers. [`BoardIpc`] is `ipc::Service` with this event; its resources
//! live under their own prefix ([`board_config`]), apart from the `ipc::Service` ones, so
//! that neither type's stale-resource cleanup reads the other's shared memory.
//!
//! The counter holds no lock: a process killed at any point leaves nothing for the other to
//! recover but the counter's value (at worst one spurious wake-up) and, if it died asleep,
//! a waiter count that makes every later notify issue a `FUTEX_WAKE` nobody needs. Unlike
//! the socket, a notify to a listener that died does not fail: the link tells a dead peer
//! by its frames stopping, as on UDP, and iceoryx2 drops the connection when the dead
//! node's resources are cleaned.
//!
//! **The one order a waiter must keep.** iceoryx2's `Listener::timed_wait` resets its
//! notification state only after the sleep; a notifier preempted between its two state
//! steps can leave the state "pending" with the counter already drained, and a second
//! `timed_wait` straight after would sleep through the next notification (which sees the
//! state pending and skips the counter). So a caller takes what is pending with `try_wait`
//! first — with this trigger a few atomics — and sleeps only if it took nothing: [`wait`].

use core::fmt::Debug;
use core::marker::PhantomData;
use core::mem::MaybeUninit;
use core::ptr::NonNull;
use core::time::Duration;
use std::sync::atomic::{AtomicU32, Ordering};

use iceoryx2::prelude::*;
use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use iceoryx2_bb_lock_free::mpmc::counting_bit_set::RelocatableCountingBitSet;
use iceoryx2_bb_system_types::file_name::FileName;
use iceoryx2_bb_system_types::path::Path;
use iceoryx2_cal::dynamic_storage::DynamicStorage;
use iceoryx2_cal::event::common::EventImpl;
use iceoryx2_cal::event::trigger::{Configuration, HandlerInterface, State, WaiterInterface};
use iceoryx2_cal::event::{ListenerCreateError, ListenerWaitError, NotifierNotifyError, NotifierOpenError};
use iceoryx2_cal::named_concept::{NamedConceptPathHintRemoveError, NamedConceptRemoveError};
use iceoryx2_cal::shm_allocator::bump_allocator::BumpAllocator;
use iceoryx2_cal::shm_allocator::pool_allocator::PoolAllocator;
use iceoryx2_cal::*;

/// The counter a notifier increments: more than this many notifications not yet taken is
/// reported as a full buffer (iceoryx2 treats that as delivered).
const MAX_PENDING: u32 = 1 << 30;

/// The futex trigger's part of the event's shared state.
#[derive(Debug)]
#[repr(C)]
pub struct FutexMgmt {
    /// Notifications not yet taken (the futex word).
    pending: AtomicU32,
    /// Listener threads inside `FUTEX_WAIT` (or about to enter it).
    sleepers: AtomicU32,
}

// SAFETY: two `AtomicU32`s, `#[repr(C)]`: no pointers, valid in any process's mapping.
unsafe impl ZeroCopySend for FutexMgmt {}

fn futex(word: &AtomicU32, op: libc::c_int, val: u32, timeout: *const libc::timespec) -> libc::c_long {
    // SAFETY: `word` is a live, aligned u32 (in shared memory both processes map); a shared
    // (not FUTEX_PRIVATE) operation, since the peer is another process. FUTEX_WAIT reads
    // `timeout` (relative, monotonic) or sleeps unbounded on null; FUTEX_WAKE ignores it.
    unsafe { libc::syscall(libc::SYS_futex, word.as_ptr(), op, val, timeout, std::ptr::null::<u32>(), 0u32) }
}

fn errno() -> libc::c_int {
    std::io::Error::last_os_error().raw_os_error().unwrap_or(0)
}

/// Whether this kernel (or its seccomp filter) lets the process use shared futexes: one
/// `FUTEX_WAKE` on a word nobody waits on, which returns 0.
pub fn check_futex() -> Result<(), String> {
    if futex(&AtomicU32::new(0), libc::FUTEX_WAKE, 1, std::ptr::null()) == 0 {
        Ok(())
    } else {
        Err(format!(
            "the futex syscall is not available ({}): the blackboard link wakes on it; use another link",
            std::io::Error::last_os_error()
        ))
    }
}

impl FutexMgmt {
    fn notify(&self) -> Result<(), NotifierNotifyError> {
        if self.pending.fetch_add(1, Ordering::SeqCst) >= MAX_PENDING {
            self.pending.fetch_sub(1, Ordering::SeqCst);
            return Err(NotifierNotifyError::BufferIsFull);
        }
        // Dekker with `wait`: either the sleeper's increment is seen here, or its read of
        // `pending` sees this notification and it does not sleep.
        if self.sleepers.load(Ordering::SeqCst) > 0 {
            futex(&self.pending, libc::FUTEX_WAKE, i32::MAX as u32, std::ptr::null());
        }
        Ok(())
    }

    /// Returns once a notification is pending or `timeout` (None: never) has passed, or at
    /// once if the futex syscall fails other than by a signal, a changed counter or the
    /// timeout (it cannot with a live mapping; [`check_futex`] checks it exists at all).
    fn wait(&self, timeout: Option<Duration>) {
        let deadline = timeout
            .map(|t| reblend_sys::monotonic_ns().saturating_add(u64::try_from(t.as_nanos()).unwrap_or(u64::MAX)));
        loop {
            if self.pending.load(Ordering::SeqCst) > 0 {
                return;
            }
            let ts = match deadline {
                None => None,
                Some(d) => {
                    let left = d.saturating_sub(reblend_sys::monotonic_ns());
                    if left == 0 {
                        return;
                    }
                    Some(reblend_sys::timespec(left))
                }
            };
            self.sleepers.fetch_add(1, Ordering::SeqCst);
            let failed = self.pending.load(Ordering::SeqCst) == 0
                && futex(&self.pending, libc::FUTEX_WAIT, 0, ts.as_ref().map_or(std::ptr::null(), |t| t as *const _))
                    != 0
                // EAGAIN (a notification came), EINTR (a signal) and ETIMEDOUT end up back
                // at the checks above; anything else would make this loop spin.
                && !matches!(errno(), libc::EAGAIN | libc::EINTR | libc::ETIMEDOUT);
            self.sleepers.fetch_sub(1, Ordering::SeqCst);
            if failed {
                return;
            }
        }
    }
}

/// Either end of the futex trigger: a notifier's (`HandlerInterface`) or a listener's
/// (`WaiterInterface`) — both are a pointer to the counter.
#[derive(Debug)]
pub struct FutexEnd<E, Storage> {
    /// Into the event's shared state, which the `EventImpl` handle or waiter owning this
    /// keeps mapped for as long as it lives.
    mgmt: *const FutexMgmt,
    _data: PhantomData<(E, Storage)>,
}

// SAFETY: the pointer is to atomics in shared memory, mapped for the end's life.
unsafe impl<E, Storage> Send for FutexEnd<E, Storage> {}
// SAFETY: as above; every access is atomic.
unsafe impl<E, Storage> Sync for FutexEnd<E, Storage> {}

impl<E, Storage> Abandonable for FutexEnd<E, Storage> {
    unsafe fn abandon_in_place(_this: NonNull<Self>) {}
}

impl<E, Storage> FutexEnd<E, Storage> {
    fn mgmt(&self) -> &FutexMgmt {
        // SAFETY: see the field's doc.
        unsafe { &*self.mgmt }
    }
}

impl<E: event::event_state::EventState, Storage: DynamicStorage<State<E, FutexMgmt>>>
    HandlerInterface<E, FutexMgmt, Storage> for FutexEnd<E, Storage>
{
    fn open(_name: &FileName, _config: &Configuration, mgmt: &FutexMgmt) -> Result<Self, NotifierOpenError> {
        Ok(Self { mgmt, _data: PhantomData })
    }

    fn notify(&self) -> Result<(), NotifierNotifyError> {
        self.mgmt().notify()
    }
}

impl<E: event::event_state::EventState, Storage: DynamicStorage<State<E, FutexMgmt>>>
    WaiterInterface<E, FutexMgmt, Storage> for FutexEnd<E, Storage>
{
    const IS_FILE_DESCRIPTOR_BASED: bool = false;

    unsafe fn remove(_name: &FileName, _config: &Configuration) -> Result<bool, NamedConceptRemoveError> {
        // Nothing outside the event's shared state, which iceoryx2 removes.
        Ok(true)
    }

    fn remove_path_hint(_value: &Path) -> Result<(), NamedConceptPathHintRemoveError> {
        Ok(())
    }

    fn create(
        _name: &FileName,
        _config: &Configuration,
        mgmt: &mut MaybeUninit<FutexMgmt>,
    ) -> Result<Self, ListenerCreateError> {
        if check_futex().is_err() {
            return Err(ListenerCreateError::InternalFailure);
        }
        let mgmt = mgmt.write(FutexMgmt { pending: AtomicU32::new(0), sleepers: AtomicU32::new(0) });
        Ok(Self { mgmt, _data: PhantomData })
    }

    fn try_wait(&self) -> Result<(), ListenerWaitError> {
        self.empty_buffer()
    }

    fn timed_wait(&self, timeout: Duration) -> Result<(), ListenerWaitError> {
        self.mgmt().wait(Some(timeout));
        self.empty_buffer()
    }

    fn blocking_wait(&self) -> Result<(), ListenerWaitError> {
        self.mgmt().wait(None);
        self.empty_buffer()
    }

    fn empty_buffer(&self) -> Result<(), ListenerWaitError> {
        // A read-modify-write, so that the bits iceoryx2 reads next are those of every
        // notification counted here.
        self.mgmt().pending.swap(0, Ordering::SeqCst);
        Ok(())
    }
}

/// iceoryx2's event concept on the futex trigger, its state in POSIX shared memory.
pub type FutexEvent = EventImpl<
    RelocatableCountingBitSet,
    FutexMgmt,
    FutexStorage,
    FutexEnd<RelocatableCountingBitSet, FutexStorage>,
    FutexEnd<RelocatableCountingBitSet, FutexStorage>,
>;

/// Where [`FutexEvent`]'s state lives: POSIX shared memory, as for iceoryx2's own events.
type FutexStorage = dynamic_storage::posix_shared_memory::Storage<State<RelocatableCountingBitSet, FutexMgmt>>;

/// `iceoryx2::service::ipc::Service` with the futex event: the blackboard robot link's
/// service type. Every other concept is `ipc::Service`'s.
#[derive(Debug, Clone)]
pub struct BoardIpc {}

impl iceoryx2::service::Service for BoardIpc {
    type StaticStorage = static_storage::recommended::Ipc;
    type ConfigSerializer = serialize::recommended::Recommended;
    type PersistentDynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
        dynamic_storage::recommended::PersistentIpc<T>;
    type Bag = bag::recommended::Recommended;
    type DynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> = dynamic_storage::recommended::Ipc<T>;
    type ServiceNameHasher = hash::recommended::Recommended;
    type SharedMemory = shared_memory::recommended::Ipc<PoolAllocator>;
    type ResizableSharedMemory = resizable_shared_memory::recommended::Ipc<PoolAllocator>;
    type Connection = zero_copy_connection::recommended::Ipc;
    type Event = FutexEvent;
    type Monitoring = monitoring::recommended::Ipc;
    type Reactor = reactor::recommended::Ipc;
    type ArcThreadSafetyPolicy<T: Send + Debug + Abandonable> = arc_sync_policy::single_threaded::SingleThreaded<T>;
    type BlackboardMgmt<KeyType: Send + Sync + Debug + ZeroCopySend + 'static> =
        dynamic_storage::recommended::Ipc<KeyType>;
    type BlackboardPayload = shared_memory::recommended::Ipc<BumpAllocator>;
    type UniqueId = iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
}

impl iceoryx2::service::internal::ServiceInternal<BoardIpc> for BoardIpc {}

/// Sleeps on a [`BoardIpc`] listener until a notification or `timeout`, and takes what is
/// pending; true if there was any. `try_wait` first: it resets iceoryx2's notification
/// state before the sleep (the module doc's "one order a waiter must keep").
/// Allocation-free.
pub fn wait(listener: &iceoryx2::port::listener::Listener<BoardIpc>, timeout: Duration) -> bool {
    let mut woke = false;
    let _ = listener.try_wait(|_| woke = true);
    if !woke {
        let _ = listener.timed_wait(|_| woke = true, timeout);
    }
    woke
}

/// The file prefix of [`BoardIpc`]'s resources (iceoryx2's own is `iox2_`).
pub const BOARD_PREFIX: &str = "rbx2_";

/// reblend's iceoryx2 configuration ([`super::iceoryx_config`]) with [`BOARD_PREFIX`].
pub fn board_config() -> Result<Config, String> {
    let mut config = super::iceoryx_config()?;
    config.global.prefix = BOARD_PREFIX.try_into().map_err(|e| format!("iceoryx2 prefix {BOARD_PREFIX:?}: {e:?}"))?;
    Ok(config)
}

/// A [`BoardIpc`] node named `name`, as [`super::node`] creates an `ipc::Service` one.
pub fn board_node(name: &str) -> Result<Node<BoardIpc>, String> {
    super::node_of::<BoardIpc>(name, &board_config()?)
}
