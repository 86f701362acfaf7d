//! The IPC contract shared by every process (iceoryx2 zero-copy channels):
//! - [`payloads`]: every message, with its encoder and its validating decoder;
//! - [`services`]: service names, every QoS value, and the builders (`open` for clients,
//!   `open_or_create` for the daemon and the robot peers, as iceoryx2 names them);
//! - [`wake`]: the wake-up events beside the env and command services;
//! - [`account`]: the env account, one publisher's own results, as a text line;
//! - [`outcome`]: the outcome service's request and answer (a client → lwr-sim);
//! - [`stop_socket`]: the stop socket, the connectionless path of `stop` beside iceoryx2;
//! - [`board`] and [`futex`]: the blackboard robot link's ends and its futex wake-up;
//! - [`schema`]: the contract as data, from which the Python client's module is generated.
//!
//! Nothing here runs on the RT thread: the daemon's real-time loop makes no iceoryx2 call.
//!
//! Rules (DESIGN.md, "IPC contracts"):
//! - every payload is `#[repr(C)]`, fixed-size, [`ZeroCopySend`] with an explicit type name
//!   and a [`SCHEMA`] version as its first field;
//! - every field is valid for *any* bit pattern: codes are `u32` decoded with validation,
//!   floats are checked finite, byte strings carry a length that is clamped and checked;
//!   a client can write anything into shared memory and the daemon must survive it;
//! - service names come from [`ServiceNames`], under `reblend/<instance>/…`;
//! - every QoS value is set explicitly ([`qos`]), identically in every process;
//! - the iceoryx2 configuration is built in code ([`iceoryx_config`]), never looked up
//!   relative to the working directory.
#![deny(missing_docs)]

/// Schema version carried by every payload; bumped on any layout change.
pub const SCHEMA: u32 = 8;
/// Largest environment-state dimension a payload carries.
pub const MAX_Q: usize = 8;
/// Largest DoF count a payload carries (the LWR 4+ has 7).
pub const MAX_DOF: usize = reblend_lwr::MAX_DOF;
/// Largest metric dimension (`MAX_Q × MAX_Q` Z entries).
pub const MAX_METRIC: usize = MAX_Q * MAX_Q;
/// Bytes of a path or message.
pub const TEXT: usize = 256;
/// Largest weights reported in telemetry.
pub const TOP_WEIGHTS: usize = 4;

pub mod account;
pub mod board;
pub mod futex;
pub mod outcome;
pub mod payloads;
pub mod schema;
pub mod services;
pub mod stop_socket;
pub mod wake;
pub mod world;

pub use account::{ENV_ACCOUNT_QUERY, EnvAccount};
pub use outcome::*;
pub use payloads::*;
pub use services::*;
pub use stop_socket::{STOP_DATAGRAM, STOP_DATAGRAMS_PER_PASS, StopSocket, stop_socket_path};
pub use wake::{EventListener, TakenListener, TakenNotifier, WakeListener, Waker};
pub use world::{WorldKind, WorldView};

use iceoryx2::prelude::*;

/// The environment variable that puts iceoryx2's files (its node and service records)
/// under another directory than `/tmp/iceoryx2/`: the systemd unit sets it to its runtime
/// directory, which the service user owns, and every client of that daemon sets the same.
/// (Under `/tmp/iceoryx2/`, whoever ran iceoryx2 first owns the directory: a harness run
/// as root first locked the service user out.)
pub const ROOT_ENV: &str = "REBLEND_IPC_ROOT";

/// The iceoryx2 configuration every reblend process uses: the built-in defaults, built in
/// code (iceoryx2 otherwise looks for `./config/iceoryx2.toml` relative to the working
/// directory, so processes started from different folders could silently miss each other),
/// with the root directory of [`ROOT_ENV`] when it is set: an absolute path, created
/// (mode 0700) if missing.
pub fn iceoryx_config() -> Result<Config, String> {
    let mut config = Config::default();
    if let Some(root) = std::env::var_os(ROOT_ENV) {
        let text = root.to_str().ok_or_else(|| format!("{ROOT_ENV}: not valid UTF-8"))?;
        if !text.starts_with('/') {
            return Err(format!("{ROOT_ENV} = {text:?}: must be an absolute directory path"));
        }
        let dir = if text.ends_with('/') { text.to_string() } else { format!("{text}/") };
        {
            use std::os::unix::fs::DirBuilderExt as _;
            std::fs::DirBuilder::new()
                .recursive(true)
                .mode(0o700)
                .create(&dir)
                .map_err(|e| format!("{ROOT_ENV} = {text:?}: creating the directory: {e}"))?;
        }
        let path = iceoryx2_bb_system_types::path::Path::new(dir.as_bytes())
            .map_err(|e| format!("{ROOT_ENV} = {text:?}: not a path iceoryx2 accepts ({e:?})"))?;
        config.global.set_root_path(&path);
    }
    Ok(config)
}

/// The directory iceoryx2 keeps this process's records under: [`ROOT_ENV`]'s, or
/// iceoryx2's default (`/tmp/iceoryx2/`), without its trailing slash.
pub fn root_dir() -> Result<std::path::PathBuf, String> {
    use iceoryx2_bb_system_types::path::SemanticString as _;
    let config = iceoryx_config()?;
    let bytes = config.global.root_path().as_bytes();
    let text = std::str::from_utf8(bytes).map_err(|_| "the iceoryx2 root is not valid UTF-8".to_string())?;
    let trimmed = text.trim_end_matches('/');
    Ok(std::path::PathBuf::from(if trimmed.is_empty() { "/" } else { trimmed }))
}

/// Refuses an iceoryx2 root a daemon cannot trust ([`root_dir`]): one that exists and is
/// another user's than this process's effective one and root's, or that others may write
/// into (world-writable; group-writable unless it is this user's own), or that lies under a
/// directory such a user could rename it in (a non-sticky directory writable by others, or
/// one owned by another user). Whoever can write the root can pre-create
/// `reblend/<instance>/command` and the other services with QoS and limits of their own
/// (a daemon then fails to start, or serves on their terms). A root that does not exist yet
/// is fine: it is created this process's own (0700 with [`ROOT_ENV`]).
pub fn check_root() -> Result<(), String> {
    let dir = root_dir()?;
    // SAFETY: geteuid has no preconditions and cannot fail.
    let euid = unsafe { libc::geteuid() };
    check_root_dir(&dir, euid)
}

/// [`check_root`] for `dir` and the effective uid `euid`.
pub fn check_root_dir(dir: &std::path::Path, euid: u32) -> Result<(), String> {
    use std::os::unix::fs::MetadataExt as _;
    let fix = if std::env::var_os(ROOT_ENV).is_some() {
        format!("point {ROOT_ENV} at a directory of this user's (the systemd unit uses /run/reblend/iceoryx2)")
    } else {
        format!("set {ROOT_ENV} to a directory of this user's (the systemd unit uses /run/reblend/iceoryx2)")
    };
    let describe = |m: &std::fs::Metadata| format!("owner {}, mode {:04o}", user_name(m.uid()), m.mode() & 0o7777);
    let meta = match std::fs::symlink_metadata(dir) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(format!("the iceoryx2 root {}: {e}", dir.display())),
    };
    let trusted = |uid: u32| uid == euid || uid == 0;
    let target = if meta.file_type().is_symlink() {
        if !trusted(meta.uid()) {
            return Err(format!(
                "the iceoryx2 root {} is a symbolic link of another user ({}): reblendd refuses it; remove it, or {fix}",
                dir.display(),
                describe(&meta)
            ));
        }
        std::fs::metadata(dir).map_err(|e| format!("the iceoryx2 root {}: {e}", dir.display()))?
    } else {
        meta
    };
    if !target.is_dir() {
        return Err(format!("the iceoryx2 root {} is not a directory ({})", dir.display(), describe(&target)));
    }
    let mode = target.mode();
    let why = if !trusted(target.uid()) {
        Some(format!("belongs to another user than this process's (uid {euid}) and root"))
    } else if mode & 0o002 != 0 {
        Some("is writable by every user".to_string())
    } else if mode & 0o020 != 0 && target.uid() != euid {
        Some(format!("is writable by its group and not this process's own (uid {euid})"))
    } else {
        None
    };
    if let Some(why) = why {
        return Err(format!(
            "the iceoryx2 root {} ({}) {why}: whoever can write it can pre-create reblend's services with limits of \
             their own, so reblendd refuses it. Remove the directory (reblendd creates it, mode 0700), \
             `chown {euid} {0}` and `chmod go-w {0}` it if its contents are trusted, or {fix}",
            dir.display(),
            describe(&target)
        ));
    }
    // Its ancestors: nobody but this user and root may rename the root away and put theirs.
    for parent in dir.ancestors().skip(1) {
        let Ok(m) = std::fs::metadata(parent) else { continue };
        let open = m.mode() & 0o022 != 0 && m.mode() & 0o1000 == 0;
        if !trusted(m.uid()) || open {
            return Err(format!(
                "the iceoryx2 root {} lies under {} ({}), which {}: they could replace the root, so reblendd refuses it; {fix}",
                dir.display(),
                parent.display(),
                describe(&m),
                if open { "others may write without the sticky bit" } else { "belongs to another user" }
            ));
        }
    }
    Ok(())
}

/// `uid N (name)` from /etc/passwd, or `uid N`.
fn user_name(uid: u32) -> String {
    let name = std::fs::read_to_string("/etc/passwd").ok().and_then(|p| {
        p.lines().find_map(|l| {
            let mut f = l.split(':');
            let name = f.next()?;
            (f.nth(1)?.parse::<u32>().ok()? == uid).then(|| name.to_string())
        })
    });
    match name {
        Some(n) => format!("uid {uid} ({n})"),
        None => format!("uid {uid}"),
    }
}

/// Creates a node named `name` with reblend's config and iceoryx2's own signal handling
/// disabled (ctrlc owns SIGINT/SIGTERM).
pub fn node(name: &str) -> Result<Node<ipc::Service>, String> {
    node_of::<ipc::Service>(name, &iceoryx_config()?)
}

/// A node of service type `S` named `name` with `config`, iceoryx2's signal handling
/// disabled: [`node`], and [`futex::board_node`] with its own prefix.
fn node_of<S: iceoryx2::service::Service>(name: &str, config: &Config) -> Result<Node<S>, String> {
    let node_name: NodeName = name.try_into().map_err(|e| format!("node name {name:?}: {e:?}"))?;
    NodeBuilder::new()
        .name(&node_name)
        .config(config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<S>()
        .map_err(|e| format!("creating iceoryx2 node {name:?}: {e:?}"))
}

/// Removes the iceoryx2 resources of dead nodes (a crashed predecessor's), of both service
/// types: `ipc::Service` and the blackboard link's [`futex::BoardIpc`]. Returns how many
/// dead nodes were cleaned.
pub fn remove_stale_resources() -> usize {
    fn clean<S: iceoryx2::service::Service>(config: &Config) -> usize {
        let mut cleaned = 0;
        let _ = Node::<S>::list(config, |state| {
            if let NodeState::<S>::Dead(view) = state
                && view.try_remove_stale_resources().is_ok()
            {
                cleaned += 1;
            }
            CallbackProgression::Continue
        });
        cleaned
    }
    let ipc = iceoryx_config().map_or(0, |c| clean::<ipc::Service>(&c));
    ipc + futex::board_config().map_or(0, |c| clean::<futex::BoardIpc>(&c))
}

/// Whether a reblendd process holds an instance, as iceoryx2's node list tells.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Presence {
    /// A live process holds the daemon's command node.
    Alive,
    /// The list was read, every node in it was readable, and none alive is the daemon's.
    Gone,
    /// Cannot tell: the list could not be read, or a live node in it could not (another
    /// user's, say: a daemon running as the service user).
    Unknown,
}

/// Whether a live process holds reblendd's command node for `instance` (the daemon
/// creates it at start and it goes when the process exits).
pub fn daemon_presence(instance: &str) -> Presence {
    use iceoryx2::node::NodeView;
    let want = format!("reblendd-{instance}-cmd");
    let Ok(config) = iceoryx_config() else { return Presence::Unknown };
    let mut presence = Presence::Gone;
    let listed = Node::<ipc::Service>::list(&config, |state| match state {
        NodeState::<ipc::Service>::Alive(view) => match view.details() {
            Some(d) if d.name().as_str() == want => {
                presence = Presence::Alive;
                CallbackProgression::Stop
            }
            Some(_) => CallbackProgression::Continue,
            None => {
                presence = Presence::Unknown;
                CallbackProgression::Continue
            }
        },
        NodeState::<ipc::Service>::Inaccessible(_) => {
            presence = Presence::Unknown;
            CallbackProgression::Continue
        }
        // Undefined: a node another process is creating or removing right now; a daemon
        // that holds its instance created its node at start, so this is not it.
        NodeState::<ipc::Service>::Undefined(_) | NodeState::<ipc::Service>::Dead(_) => CallbackProgression::Continue,
    });
    match (listed, presence) {
        (_, Presence::Alive) => Presence::Alive,
        (Err(_), _) => Presence::Unknown,
        (Ok(_), p) => p,
    }
}

/// True while a live process holds reblendd's command node for `instance`
/// ([`daemon_presence`] is [`Presence::Alive`]).
pub fn daemon_alive(instance: &str) -> bool {
    daemon_presence(instance) == Presence::Alive
}

/// Checks an instance name: 1–64 characters of `[A-Za-z0-9_-]`.
pub fn check_instance(name: &str) -> Result<(), String> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if ok {
        Ok(())
    } else {
        Err(format!("instance name {name:?} must be 1–64 characters of letters, digits, '_' or '-'"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An iceoryx2 root of another user, or one others may write, is refused naming the
    /// path, its owner and mode; this user's own (and a missing one) is used.
    #[test]
    fn a_root_of_another_user_or_writable_by_others_is_refused() {
        use std::os::unix::fs::PermissionsExt as _;
        let base = std::env::temp_dir().join(format!("reblend-ipc-root-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        std::fs::create_dir_all(&base).unwrap();
        let euid = unsafe { libc::geteuid() };
        let dir = base.join("iox");
        assert!(check_root_dir(&dir, euid).is_ok(), "a missing root is created by the daemon");
        std::fs::create_dir(&dir).unwrap();
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).unwrap();
        assert!(check_root_dir(&dir, euid).is_ok());
        // Seen as another user (uid 65534 is not the owner; the owner is not root for it
        // unless we are root: then root's 0700 dir is trusted by anyone, as it should be).
        if euid != 0 {
            let e = check_root_dir(&dir, 65534).unwrap_err();
            assert!(
                e.contains(&dir.display().to_string()) && e.contains("another user") && e.contains("mode 0700"),
                "{e}"
            );
        }
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o777)).unwrap();
        let e = check_root_dir(&dir, euid).unwrap_err();
        assert!(e.contains("writable by every user") && e.contains("mode 0777"), "{e}");
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o770)).unwrap();
        assert!(check_root_dir(&dir, euid).is_ok(), "group-writable and our own: a deliberate group");
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).unwrap();
        // A parent others may write without the sticky bit.
        std::fs::set_permissions(&base, std::fs::Permissions::from_mode(0o777)).unwrap();
        let e = check_root_dir(&dir, euid).unwrap_err();
        assert!(e.contains("lies under") && e.contains("sticky"), "{e}");
        std::fs::set_permissions(&base, std::fs::Permissions::from_mode(0o1777)).unwrap();
        assert!(check_root_dir(&dir, euid).is_ok(), "a sticky parent, as /tmp");
        std::fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn instance_names_are_checked() {
        assert!(check_instance("test-1_a").is_ok());
        assert!(
            check_instance("").is_err() && check_instance("a/b").is_err() && check_instance(&"x".repeat(65)).is_err()
        );
    }
}
