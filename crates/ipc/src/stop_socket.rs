//! The stop socket: a Unix datagram socket the daemon binds per instance beside iceoryx2's
//! files (`<iceoryx2 root>/reblend-<instance>.stop`), the one path to `stop` that no client
//! can exhaust. The stop service is a request-response service with a fixed number of
//! connections, and iceoryx2 cannot drop an idle connection from the server's side, so a
//! process holding all of them kept every `reblend stop` out. A datagram socket has no
//! connections to hold: each datagram is read once and forgotten.
//!
//! The wire: a client sends the 4 bytes `stop` from a socket bound to an address of its own
//! (an abstract one: `reblend_client::stop` connects it to the daemon's path, so only the
//! daemon can answer it); the daemon runs the same Stop as a stop request and answers the
//! sender, if it bound an address, with [`encode_answer`]: the reply code's word, a space,
//! the message (`ok stopping: decelerating to a hold`, `refused not running …`). Any other
//! datagram is ignored (and counted). The socket's mode is [`STOP_SOCKET_MODE`]: who may
//! use the IPC (iceoryx2's files are its user's, 0600) may stop; nobody else.

use std::io::ErrorKind;
use std::os::unix::fs::{FileTypeExt as _, MetadataExt as _, PermissionsExt as _};
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};

use crate::payloads::ReplyCode;

/// The one datagram the daemon acts on.
pub const STOP_DATAGRAM: &[u8] = b"stop";
/// The stop socket's mode: the same access as iceoryx2's files (their user's), so whoever
/// may use the IPC may stop, and nobody else.
pub const STOP_SOCKET_MODE: u32 = 0o600;
/// Datagrams the command loop reads at most each time it looks at the socket: a flood
/// costs one read per datagram and never more than this many before the next command batch.
pub const STOP_DATAGRAMS_PER_PASS: usize = 64;
/// Bytes of a datagram read: more than `stop`, so a longer datagram is told apart (the
/// kernel discards the rest of it in the same read).
const READ_BYTES: usize = 16;

/// The stop socket's path for `instance`: `reblend-<instance>.stop` in the iceoryx2 root
/// ([`crate::root_dir`]), a directory the daemon checks is its own at start.
pub fn stop_socket_path(instance: &str) -> Result<PathBuf, String> {
    crate::check_instance(instance)?;
    Ok(crate::root_dir()?.join(format!("reblend-{instance}.stop")))
}

/// The word of `code` in an answer.
fn code_word(code: ReplyCode) -> &'static str {
    match code {
        ReplyCode::Ok => "ok",
        ReplyCode::BadRequest => "bad-request",
        ReplyCode::Refused => "refused",
        ReplyCode::Failed => "failed",
        ReplyCode::Busy => "busy",
    }
}

/// The daemon's answer to a stop datagram: the code's word, a space, the message.
pub fn encode_answer(code: ReplyCode, message: &str) -> Vec<u8> {
    format!("{} {message}", code_word(code)).into_bytes()
}

/// An answer read back: `None` if it is not one ([`encode_answer`]).
pub fn decode_answer(bytes: &[u8]) -> Option<(ReplyCode, String)> {
    let text = std::str::from_utf8(bytes).ok()?;
    let (word, message) = text.split_once(' ').unwrap_or((text, ""));
    let codes = [ReplyCode::Ok, ReplyCode::BadRequest, ReplyCode::Refused, ReplyCode::Failed, ReplyCode::Busy];
    let code = codes.into_iter().find(|c| code_word(*c) == word)?;
    Some((code, message.to_string()))
}

/// What one pass over the stop socket did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Drained {
    /// Stop datagrams served.
    pub stops: usize,
    /// Other datagrams, ignored.
    pub ignored: usize,
}

/// The daemon's end: bound non-blocking at start, removed when dropped.
#[derive(Debug)]
pub struct StopSocket {
    socket: UnixDatagram,
    path: PathBuf,
    /// The socket file's device and inode: only this file is removed at the end.
    file: (u64, u64),
}

impl StopSocket {
    /// Binds `instance`'s stop socket ([`stop_socket_path`]); see [`StopSocket::bind_at`].
    /// Call it once this process holds the instance (its command server), so the socket it
    /// replaces is a dead daemon's.
    pub fn bind(instance: &str) -> Result<Self, String> {
        Self::bind_at(stop_socket_path(instance)?)
    }

    /// Binds a datagram socket at `path`, non-blocking, mode [`STOP_SOCKET_MODE`]. A socket
    /// already there (a killed daemon's) is removed first; anything else (a regular file, a
    /// symbolic link, a directory) is refused and left as it is.
    pub fn bind_at(path: PathBuf) -> Result<Self, String> {
        let shown = path.display();
        match std::fs::symlink_metadata(&path) {
            Ok(m) if m.file_type().is_socket() => std::fs::remove_file(&path)
                .map_err(|e| format!("the stop socket {shown}: removing a previous run's socket: {e}"))?,
            Ok(m) => {
                let t = m.file_type();
                let kind = if t.is_symlink() {
                    "a symbolic link"
                } else if t.is_dir() {
                    "a directory"
                } else if t.is_file() {
                    "a regular file"
                } else {
                    "not a socket"
                };
                return Err(format!(
                    "the stop socket path {shown} is {kind} (owner uid {}, mode {:04o}), not a socket a previous \
                     reblendd left: reblendd removes only sockets there and refuses to start. Remove it \
                     (`rm {shown}`) if nothing needs it, or find who put it in the iceoryx2 root",
                    m.uid(),
                    m.mode() & 0o7777
                ));
            }
            Err(e) if e.kind() == ErrorKind::NotFound => {}
            Err(e) => return Err(format!("the stop socket {shown}: {e}")),
        }
        let socket = UnixDatagram::bind(&path).map_err(|e| format!("binding the stop socket {shown}: {e}"))?;
        let made = (|| {
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(STOP_SOCKET_MODE))?;
            socket.set_nonblocking(true)?;
            std::fs::symlink_metadata(&path)
        })();
        match made {
            Ok(m) => Ok(Self { socket, path, file: (m.dev(), m.ino()) }),
            Err(e) => {
                let _ = std::fs::remove_file(&path);
                Err(format!("the stop socket {shown}: {e}"))
            }
        }
    }

    /// Where it is bound.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The descriptor, to `ppoll` beside others. Valid while `self` lives.
    pub fn fd(&self) -> std::os::fd::RawFd {
        use std::os::fd::AsRawFd as _;
        self.socket.as_raw_fd()
    }

    /// Reads at most `max` pending datagrams, one read each: every `stop` runs `stop` and
    /// gets its answer (code, message) sent back to the sender's address, if it bound one;
    /// anything else is ignored. Never blocks.
    pub fn drain(&self, max: usize, mut stop: impl FnMut() -> (ReplyCode, String)) -> Drained {
        let mut done = Drained::default();
        let mut buf = [0u8; READ_BYTES];
        for _ in 0..max {
            let (n, from) = match self.socket.recv_from(&mut buf) {
                Ok(got) => got,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(_) => break, // WouldBlock: nothing more pending
            };
            if &buf[..n] != STOP_DATAGRAM {
                done.ignored += 1;
                continue;
            }
            let (code, message) = stop();
            done.stops += 1;
            if !from.is_unnamed() {
                // Best effort: a sender gone or not reading falls back to the stop service.
                let _ = self.socket.send_to_addr(&encode_answer(code, &message), &from);
            }
        }
        done
    }
}

impl Drop for StopSocket {
    fn drop(&mut self) {
        let ours = std::fs::symlink_metadata(&self.path).is_ok_and(|m| (m.dev(), m.ino()) == self.file);
        if ours {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("reblend-stop-socket-{}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    /// A regular file or a symbolic link at the path is refused, named, and left alone; a
    /// stale socket is replaced; the socket goes when dropped.
    #[test]
    fn only_a_stale_socket_is_replaced() {
        let dir = temp("plant");
        let path = dir.join("reblend-x.stop");
        std::fs::write(&path, "mine").unwrap();
        let e = StopSocket::bind_at(path.clone()).unwrap_err();
        assert!(e.contains(&path.display().to_string()) && e.contains("a regular file") && e.contains("not a socket"));
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "mine", "left as it was");
        std::fs::remove_file(&path).unwrap();
        std::os::unix::fs::symlink(dir.join("elsewhere"), &path).unwrap();
        let e = StopSocket::bind_at(path.clone()).unwrap_err();
        assert!(e.contains("a symbolic link"), "{e}");
        std::fs::remove_file(&path).unwrap();
        // A killed daemon's socket: still there, nobody bound to it.
        drop(UnixDatagram::bind(&path).unwrap());
        let s = StopSocket::bind_at(path.clone()).unwrap();
        let m = std::fs::symlink_metadata(&path).unwrap();
        assert!(m.file_type().is_socket());
        assert_eq!(m.mode() & 0o777, STOP_SOCKET_MODE);
        drop(s);
        assert!(std::fs::symlink_metadata(&path).is_err(), "removed at the end");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// `stop` runs the stop and is answered; anything else is ignored; a pass reads at
    /// most `max`.
    #[test]
    fn stops_are_answered_and_junk_is_ignored_at_most_max_a_pass() {
        let dir = temp("drain");
        let s = StopSocket::bind_at(dir.join("reblend-y.stop")).unwrap();
        let client = UnixDatagram::bind(dir.join("client")).unwrap();
        client.connect(s.path()).unwrap();
        for junk in [&b"stopp"[..], b"sto", b"", b"STOP", &[b's'; 100]] {
            client.send(junk).unwrap();
        }
        client.send(STOP_DATAGRAM).unwrap();
        let mut ran = 0;
        let d = s.drain(3, || {
            ran += 1;
            (ReplyCode::Ok, "stopping".into())
        });
        assert_eq!((d, ran), (Drained { stops: 0, ignored: 3 }, 0));
        let d = s.drain(64, || (ReplyCode::Refused, "not running".into()));
        assert_eq!(d, Drained { stops: 1, ignored: 2 });
        let mut buf = [0u8; 64];
        let n = client.recv(&mut buf).unwrap();
        assert_eq!(decode_answer(&buf[..n]), Some((ReplyCode::Refused, "not running".into())));
        assert_eq!(s.drain(64, || unreachable!()), Drained::default());
        // From an unbound sender: the stop runs, no answer goes anywhere.
        UnixDatagram::unbound().unwrap().send_to(STOP_DATAGRAM, s.path()).unwrap();
        assert_eq!(s.drain(64, || (ReplyCode::Ok, "x".into())).stops, 1);
        drop(s);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn answers_read_back() {
        for code in [ReplyCode::Ok, ReplyCode::BadRequest, ReplyCode::Refused, ReplyCode::Failed, ReplyCode::Busy] {
            assert_eq!(decode_answer(&encode_answer(code, "a b c")), Some((code, "a b c".into())));
        }
        assert_eq!(decode_answer(b"ok"), Some((ReplyCode::Ok, String::new())));
        assert_eq!(decode_answer(b"maybe so"), None);
        assert_eq!(decode_answer(&[0xff, b' ']), None);
    }
}
