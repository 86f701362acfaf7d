//! The robot link on iceoryx2's blackboard (`robot.link = "iceoryx2-board"`): each
//! direction is one blackboard holding the newest FRI frame and its writer's sequence
//! number, plus an event (`event_id_max_value(1)`) the writer notifies. Writing is
//! `EntryHandleMut::update_with_copy` (a store into shared memory), reading
//! `EntryHandle::get` (a copy) — neither allocates once the handles exist (`benches/ipc.rs`
//! counts it), so unlike publish-subscribe the RT thread calls them itself: no bridge
//! thread. `Notifier::notify` allocates only when its set of listeners changed (a peer
//! that connects or restarts), never in steady state: [`BoardEnd::take_new_peer`] tells the
//! caller when the next notification is such a one.
//!
//! Both sides open *or create* both boards with the same definition, so either may come up
//! first, and a board outlives a killed peer for as long as the survivor holds it.
//!
//! **Restarts.** iceoryx2 0.10 never releases a killed writer's entry handle (its producer
//! flag lives in the shared entry and only the writer's drop clears it), so a board has
//! [`SLOTS`] entries and a writer takes the first free one; the reader watches them all
//! and follows the one that changes. A restarted peer (after
//! [`super::remove_stale_resources`] removed the dead node's ports) thus writes the next
//! slot while the survivor keeps its handles: `SLOTS − 1` restarts of one side under a
//! running other side, then the error says to restart both. A peer that ended cleanly
//! released its entry, and its successor takes the same slot. A frame is new when its
//! sequence number differs from the last one read in its slot; a writer starts its numbers
//! at its writer id (its process id mixed with the time it opened) times 2³², so a
//! successor never repeats its predecessor's, and a frame whose high 32 bits changed is
//! from a new writer — in the same slot too.
//!
//! **Waking.** The events are [`super::futex`]'s: a notification is an atomic increment in
//! shared memory, plus a `FUTEX_WAKE` only when the peer sleeps on it. [`BoardEnd::wait`]
//! takes what is pending (a few atomics) and, only if there was nothing, sleeps in
//! `FUTEX_WAIT` until a notification or its timeout. No socket, no descriptor to drain. A
//! wait only follows a read that found nothing, and a notification of a frame already read
//! makes it return at once, without a syscall: the next read finds nothing and the wait
//! after it sleeps.

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::reader::{EntryHandle, Reader};
use iceoryx2::port::writer::{EntryHandleMut, Writer};
use iceoryx2::prelude::*;

use super::futex::BoardIpc;
use super::payloads::FriFrame;
use super::services::{ServiceNames, service_name};

/// Entries per board: one writer each, so a board survives `SLOTS − 1` writer deaths.
pub const SLOTS: usize = 8;
/// Readers per board: one per side, plus spares for a restarted side and a diagnostic tool.
const MAX_READERS: usize = 4;
/// Nodes per board.
const MAX_NODES: usize = 8;

/// One direction's value: the frame and its writer's sequence number.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("reblend::BoardSlot")]
pub struct BoardSlot {
    /// Writer's sequence number: a new frame has a new one.
    pub seq: u64,
    /// The FRI datagram's bytes.
    pub frame: FriFrame,
}

type Board = iceoryx2::service::port_factory::blackboard::PortFactory<BoardIpc, u64>;
type Event = iceoryx2::service::port_factory::event::PortFactory<BoardIpc>;

/// Opens the board `name`, or creates it; a peer creating it at the same moment makes the
/// creation fail, and the next open succeeds.
fn board(node: &Node<BoardIpc>, name: &str) -> Result<Board, String> {
    let sn = service_name(name)?;
    let mut last = String::new();
    for _ in 0..200 {
        let opened =
            node.service_builder(&sn).blackboard_opener::<u64>().max_readers(MAX_READERS).max_nodes(MAX_NODES).open();
        let open_error = match opened {
            Ok(b) => return Ok(b),
            Err(e) => format!("{e:?}"),
        };
        let empty = BoardSlot { seq: 0, frame: FriFrame::new(&[]) };
        let mut creator =
            node.service_builder(&sn).blackboard_creator::<u64>().max_readers(MAX_READERS).max_nodes(MAX_NODES);
        for key in 0..SLOTS as u64 {
            creator = creator.add::<BoardSlot>(key, empty);
        }
        match creator.create() {
            Ok(b) => return Ok(b),
            Err(e) => last = format!("open: {open_error}; create: {e:?}"),
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    Err(format!("{name}: the blackboard could be neither opened nor created ({last})"))
}

fn event(node: &Node<BoardIpc>, name: &str) -> Result<Event, String> {
    node.service_builder(&service_name(name)?)
        .event()
        .event_id_max_value(1)
        .max_notifiers(MAX_READERS)
        .max_listeners(MAX_READERS)
        .max_nodes(MAX_NODES)
        .open_or_create()
        .map_err(|e| format!("{name}: {e:?}"))
}

/// What to say when `instance`'s robot-link boards exist under iceoryx2's default file
/// prefix (`iox2_`), or `None`. Only builds from before the futex event (ARCHITECTURE
/// decision 49) made them there; this build's boards live under
/// [`super::futex::BOARD_PREFIX`], so the two ends never meet and both would only time out.
/// A dead process's boards are removed by [`super::remove_stale_resources`]: what is left
/// is a live peer's.
pub fn older_build_peer(instance: &str) -> Option<String> {
    use iceoryx2::service::Service as _;
    let config = super::iceoryx_config().ok()?;
    let names = ServiceNames::new(instance);
    let found = [&names.robot_msr_board, &names.robot_cmd_board].into_iter().any(|name| {
        service_name(name).is_ok_and(|sn| {
            iceoryx2::service::ipc::Service::does_exist(&sn, &config, MessagingPattern::Blackboard).unwrap_or(false)
        })
    });
    found.then(|| {
        format!(
            "instance '{instance}' has blackboard robot-link boards under iceoryx2's default prefix (iox2_): \
             a reblendd or lwr-sim built before the futex event made them, and it cannot meet this build's \
             ({}): build both from one tree",
            super::futex::BOARD_PREFIX
        )
    })
}

/// How long after its start an end looks for [`older_build_peer`].
pub const OLDER_BUILD_WATCH: std::time::Duration = std::time::Duration::from_secs(60);

/// Watches for [`older_build_peer`] on a thread of its own, once a second for
/// [`OLDER_BUILD_WATCH`], until `stop` says so: the first finding goes to stderr, prefixed
/// `who: `, and ends the watch. Either end may start first, so a check at open alone would
/// miss a peer that came later. Call it from a thread that is not SCHED_FIFO: a thread
/// inherits its creator's policy.
pub fn watch_for_older_builds(who: &'static str, instance: &str, stop: impl Fn() -> bool + Send + 'static) {
    let instance = instance.to_string();
    let spawned = std::thread::Builder::new().name(format!("{who}-builds")).spawn(move || {
        let until = std::time::Instant::now() + OLDER_BUILD_WATCH;
        while std::time::Instant::now() < until && !stop() {
            if let Some(msg) = older_build_peer(&instance) {
                eprintln!("{who}: {msg}");
                return;
            }
            std::thread::sleep(std::time::Duration::from_secs(1));
        }
    });
    if let Err(e) = spawned {
        eprintln!("{who}: could not start the thread that looks for an older build's link: {e}");
    }
}

/// One side of the blackboard robot link: writes its direction, reads the other.
pub struct BoardEnd {
    // Field order is drop order: handles before their ports, ports before the services.
    out: EntryHandleMut<BoardIpc, u64, BoardSlot>,
    /// The peer's board, every slot.
    inp: Vec<EntryHandle<BoardIpc, u64, BoardSlot>>,
    notifier: Notifier<BoardIpc>,
    listener: Listener<BoardIpc>,
    _writer: Writer<BoardIpc, u64>,
    _reader: Reader<BoardIpc, u64>,
    _services: (Board, Board, Event, Event),
    _node: Node<BoardIpc>,
    seq: u64,
    /// The last sequence number read in each of the peer's slots.
    seen: [u64; SLOTS],
    /// The slot the peer writes (the last one that changed).
    active: usize,
    /// A frame came from a writer not heard before (a peer that connected or restarted)
    /// and the next notification has not been sent yet.
    new_peer: bool,
    /// The slot this side writes.
    pub slot: usize,
    /// Writers heard from since open (1: the peer never restarted).
    pub peers: u64,
    /// Notify the peer after each write (false: the peer polls).
    pub notify: bool,
    /// Frames of a foreign schema version (dropped).
    pub foreign: u64,
    /// Notifications that failed.
    pub notify_errors: u64,
}

impl BoardEnd {
    /// Opens (or creates) `instance`'s boards and events as node `node_name`. The robot
    /// side (`robot = true`) writes measurements and reads commands; the other side the
    /// reverse. Allocates: call before the loop.
    pub fn open(node_name: &str, instance: &str, robot: bool) -> Result<Self, String> {
        super::futex::check_futex()?;
        let node = super::futex::board_node(node_name)?;
        let names = ServiceNames::new(instance);
        let (msr, cmd) = (board(&node, &names.robot_msr_board)?, board(&node, &names.robot_cmd_board)?);
        let (msr_ev, cmd_ev) =
            (event(&node, &names.robot_msr_board_ready)?, event(&node, &names.robot_cmd_board_ready)?);
        let (own, peer, own_ev, peer_ev) =
            if robot { (&msr, &cmd, &msr_ev, &cmd_ev) } else { (&cmd, &msr, &cmd_ev, &msr_ev) };
        let what = if robot { ["measurement", "command"] } else { ["command", "measurement"] };
        let writer = own.writer_builder().create().map_err(|e| match e {
            iceoryx2::port::writer::WriterCreateError::ExceedsMaxSupportedWriters => format!(
                "another {} already writes the {} board of instance '{instance}': is a second one running on it?",
                if robot { "robot (lwr-sim)" } else { "reblendd" },
                what[0]
            ),
            e => format!("{} board writer: {e:?}", what[0]),
        })?;
        let reader = peer.reader_builder().create().map_err(|e| format!("{} board reader: {e:?}", what[1]))?;
        let mut taken = None;
        for key in 0..SLOTS {
            match writer.entry::<BoardSlot>(&(key as u64)) {
                Ok(handle) => {
                    taken = Some((key, handle));
                    break;
                }
                Err(iceoryx2::port::writer::EntryHandleMutError::HandleAlreadyExists) => continue,
                Err(e) => return Err(format!("{} board entry {key}: {e:?}", what[0])),
            }
        }
        let Some((slot, out)) = taken else {
            return Err(format!(
                "every one of the {} board's {SLOTS} slots holds the writer of a process that died (iceoryx2 0.10 \
                 never releases a killed writer's entry): stop the peer too, then start both",
                what[0]
            ));
        };
        let inp = (0..SLOTS as u64)
            .map(|key| reader.entry::<BoardSlot>(&key))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| format!("{} board entry: {e:?}", what[1]))?;
        let notifier = own_ev.notifier_builder().create().map_err(|e| format!("{} notifier: {e:?}", what[0]))?;
        let listener = peer_ev.listener_builder().create().map_err(|e| format!("{} listener: {e:?}", what[1]))?;
        // What the peer (or a dead predecessor) left on the board is not new.
        let mut seen = [0; SLOTS];
        for (seen, entry) in seen.iter_mut().zip(&inp) {
            *seen = entry.get().seq;
        }
        let seq = u64::from(std::process::id() ^ (reblend_sys::monotonic_ns() as u32)) << 32;
        Ok(Self {
            out,
            inp,
            notifier,
            listener,
            _writer: writer,
            _reader: reader,
            _services: (msr, cmd, msr_ev, cmd_ev),
            _node: node,
            seq,
            seen,
            active: 0,
            new_peer: false,
            slot,
            peers: 0,
            notify: true,
            foreign: 0,
            notify_errors: 0,
        })
    }

    /// Writes one frame and notifies the peer (if `notify`). Allocation-free in steady
    /// state (see the module doc).
    pub fn send(&mut self, bytes: &[u8]) {
        self.write(bytes);
        self.notify_peer();
    }

    /// Writes one frame into this side's slot, without notifying. Allocation-free.
    pub fn write(&mut self, bytes: &[u8]) {
        self.seq = self.seq.wrapping_add(1);
        self.out.update_with_copy(BoardSlot { seq: self.seq, frame: FriFrame::new(bytes) });
    }

    /// Notifies the peer (if `notify`). Allocates once after the set of listeners changed
    /// (see [`take_new_peer`](Self::take_new_peer)), never else.
    pub fn notify_peer(&mut self) {
        if self.notify && self.notifier.notify().is_err() {
            self.notify_errors += 1;
        }
    }

    /// True once after a frame from a writer not heard before (the first peer, or one that
    /// restarted): the next [`notify_peer`](Self::notify_peer) is the one that connects to
    /// its listener, where iceoryx2 allocates.
    pub fn take_new_peer(&mut self) -> bool {
        std::mem::take(&mut self.new_peer)
    }

    /// Sleeps until the peer notifies or `timeout_ns` passes, and takes the notifications
    /// pending; true if there were any. Allocation-free. Call it after a `try_recv` that
    /// found nothing: a notification that came after that read returns at once.
    pub fn wait(&mut self, timeout_ns: u64) -> bool {
        super::futex::wait(&self.listener, std::time::Duration::from_nanos(timeout_ns))
    }

    /// The peer's frame into `buf` if it is new since the last call, without waiting.
    /// Allocation-free. The slot the peer wrote last is read first; the others only when
    /// it has nothing new (a restarted peer writes another slot).
    pub fn try_recv(&mut self, buf: &mut [u8]) -> Option<usize> {
        let mut v = *self.inp[self.active].get();
        if v.seq == self.seen[self.active] {
            let changed = (0..SLOTS).filter(|&k| k != self.active).find_map(|k| {
                let v = *self.inp[k].get();
                (v.seq != self.seen[k]).then_some((k, v))
            });
            let (k, newer) = changed?;
            self.active = k;
            v = newer;
            self.new_peer = true;
            self.peers += 1;
        } else if self.peers == 0 {
            self.new_peer = true;
            self.peers = 1;
        } else if v.seq >> 32 != self.seen[self.active] >> 32 {
            // Another writer in the same slot: the peer ended cleanly and a new one took it.
            self.new_peer = true;
            self.peers += 1;
        }
        self.seen[self.active] = v.seq;
        match v.frame.frame() {
            Ok(bytes) => {
                let n = bytes.len().min(buf.len());
                buf[..n].copy_from_slice(&bytes[..n]);
                Some(n)
            }
            Err(_) => {
                self.foreign += 1;
                None
            }
        }
    }
}
