//! The view's front door. Foxglove's SDK server (0.30) negotiates the WebSocket protocol only
//! under its current name, `foxglove.sdk.v1`. Viewers built before the rename offer only
//! `foxglove.websocket.v1` (Lichtblick before 1.22.1, the open-source Foxglove Studio), the
//! same protocol under its old name, and the SDK refuses them.
//!
//! So the view listens itself and relays each viewer to the SDK's server on a loopback port.
//! In the handshake it renames the old name to the current one when that is all the viewer
//! offers, and the answer's back. After the handshake it copies bytes both ways, blocking: a
//! viewer that reads slowly stops the relay reading, and the SDK's queue for it drops its
//! oldest messages as it would for a direct connection.

use std::io::{Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

/// The protocol's name before the SDK (what `@foxglove/ws-protocol` ≤ 0.7 offers).
const LEGACY: &str = "foxglove.websocket.v1";
/// The names the SDK's server accepts.
const CURRENT: [&str; 2] = ["foxglove.sdk.v1", "foxglove.sdk.v1.1"];
/// The longest handshake head accepted, each way.
const MAX_HEAD: usize = 16 * 1024;
/// How long a viewer (and the SDK) may take over its handshake.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(5);
/// Viewers relayed at once (two threads each); more are turned away.
pub const MAX_VIEWERS: usize = 64;

/// Accepts viewers on `listener` for as long as the process runs, each relayed to `inner`
/// (the SDK's server) on a thread of its own.
pub fn serve(listener: TcpListener, inner: SocketAddr) -> std::io::Result<()> {
    let open = Arc::new(AtomicUsize::new(0));
    std::thread::Builder::new().name("view-front".into()).spawn(move || {
        for conn in listener.incoming() {
            let Ok(viewer) = conn else { continue };
            if open.fetch_add(1, Ordering::SeqCst) >= MAX_VIEWERS {
                open.fetch_sub(1, Ordering::SeqCst);
                eprintln!("reblend view: a viewer turned away: {MAX_VIEWERS} are connected");
                continue;
            }
            let open = open.clone();
            let spawned = std::thread::Builder::new().name("view-relay".into()).spawn(move || {
                if let Err(e) = relay(viewer, inner) {
                    eprintln!("reblend view: a viewer's connection ended in its handshake: {e}");
                }
                open.fetch_sub(1, Ordering::SeqCst);
            });
            if spawned.is_err() {
                eprintln!("reblend view: a viewer turned away: no thread for it");
            }
        }
    })?;
    Ok(())
}

/// One viewer: its handshake relayed (renamed where it needs to be), then its bytes.
fn relay(viewer: TcpStream, inner: SocketAddr) -> std::io::Result<()> {
    viewer.set_read_timeout(Some(HANDSHAKE_TIMEOUT))?;
    let (head, early) = read_head(&viewer)?;
    let (head, renamed) = rename_request(&head);
    let server = TcpStream::connect(inner)?;
    server.set_read_timeout(Some(HANDSHAKE_TIMEOUT))?;
    (&server).write_all(&head)?;
    (&server).write_all(&early)?;
    let (answer, early) = read_head(&server)?;
    let answer = if renamed { rename_answer(&answer) } else { answer };
    (&viewer).write_all(&answer)?;
    (&viewer).write_all(&early)?;
    viewer.set_read_timeout(None)?;
    server.set_read_timeout(None)?;
    let _ = viewer.set_nodelay(true);
    let _ = server.set_nodelay(true);
    let (up_from, up_to) = (viewer.try_clone()?, server.try_clone()?);
    let up = std::thread::Builder::new().name("view-relay-up".into()).spawn(move || {
        let _ = std::io::copy(&mut &up_from, &mut &up_to);
        let _ = up_to.shutdown(Shutdown::Write);
    })?;
    let _ = std::io::copy(&mut &server, &mut &viewer);
    // The server closed (or the viewer's socket failed): end both, which ends the other copy.
    let _ = viewer.shutdown(Shutdown::Both);
    let _ = server.shutdown(Shutdown::Both);
    let _ = up.join();
    Ok(())
}

/// An HTTP head (through its blank line) from `s`, and what came after it.
fn read_head(mut s: &TcpStream) -> std::io::Result<(Vec<u8>, Vec<u8>)> {
    let mut buf = Vec::new();
    let mut chunk = [0u8; 2048];
    loop {
        if let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            let rest = buf.split_off(end + 4);
            return Ok((buf, rest));
        }
        if buf.len() > MAX_HEAD {
            return Err(std::io::Error::other(format!("a handshake head over {MAX_HEAD} bytes")));
        }
        match s.read(&mut chunk)? {
            0 => return Err(std::io::Error::other("closed before the end of its handshake")),
            n => buf.extend_from_slice(&chunk[..n]),
        }
    }
}

/// The value of a `Sec-WebSocket-Protocol` header line, if `line` is one.
fn protocol_value(line: &[u8]) -> Option<&str> {
    const NAME: &[u8] = b"sec-websocket-protocol:";
    let head = line.get(..NAME.len())?;
    if !head.eq_ignore_ascii_case(NAME) {
        return None;
    }
    std::str::from_utf8(&line[NAME.len()..]).ok()
}

/// The request head with the legacy protocol name renamed to the current one, where it is
/// offered and no current name is; and whether it was.
fn rename_request(head: &[u8]) -> (Vec<u8>, bool) {
    let lines: Vec<&[u8]> = head.split(|&b| b == b'\n').collect();
    let offered: Vec<&str> =
        lines.iter().filter_map(|l| protocol_value(l)).flat_map(|v| v.split(',')).map(str::trim).collect();
    if offered.iter().any(|p| CURRENT.contains(p)) || !offered.contains(&LEGACY) {
        return (head.to_vec(), false);
    }
    let out = lines
        .iter()
        .map(|l| match protocol_value(l) {
            Some(_) => format!("Sec-WebSocket-Protocol: {}\r", CURRENT[0]).into_bytes(),
            None => l.to_vec(),
        })
        .collect::<Vec<_>>()
        .join(&b'\n');
    (out, true)
}

/// The server's answer with the current protocol name renamed back to the legacy one the
/// viewer offered.
fn rename_answer(head: &[u8]) -> Vec<u8> {
    head.split(|&b| b == b'\n')
        .map(|l| match protocol_value(l) {
            Some(v) if v.trim() == CURRENT[0] => format!("Sec-WebSocket-Protocol: {LEGACY}\r").into_bytes(),
            _ => l.to_vec(),
        })
        .collect::<Vec<_>>()
        .join(&b'\n')
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request(protocols: &[&str]) -> Vec<u8> {
        let mut h = String::from("GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\n");
        for p in protocols {
            h += &format!("sec-websocket-protocol: {p}\r\n");
        }
        (h + "\r\n").into_bytes()
    }

    #[test]
    fn only_a_viewer_that_offers_just_the_old_name_is_renamed() {
        let (out, renamed) = rename_request(&request(&["foxglove.websocket.v1"]));
        assert!(renamed);
        let text = String::from_utf8(out).unwrap();
        assert!(text.contains("\r\nSec-WebSocket-Protocol: foxglove.sdk.v1\r\n"), "{text}");
        assert!(!text.contains("websocket.v1") && text.ends_with("\r\n\r\n"), "{text}");
        for offered in [&["foxglove.websocket.v1, foxglove.sdk.v1"][..], &["foxglove.sdk.v1.1"], &["chat"], &[]] {
            let head = request(offered);
            assert_eq!(rename_request(&head), (head.clone(), false), "{offered:?}");
        }
        // The offer split over two header lines counts as one.
        let head = request(&["foxglove.websocket.v1", "foxglove.sdk.v1"]);
        assert_eq!(rename_request(&head), (head.clone(), false));
    }

    #[test]
    fn the_answer_gets_the_old_name_back() {
        let answer = b"HTTP/1.1 101 Switching Protocols\r\nsec-websocket-protocol: foxglove.sdk.v1\r\nUpgrade: websocket\r\n\r\n";
        let text = String::from_utf8(rename_answer(answer)).unwrap();
        assert_eq!(
            text,
            "HTTP/1.1 101 Switching Protocols\r\nSec-WebSocket-Protocol: foxglove.websocket.v1\r\nUpgrade: websocket\r\n\r\n"
        );
        let refused = b"HTTP/1.1 400 Bad Request\r\ncontent-length: 0\r\n\r\n";
        assert_eq!(rename_answer(refused), refused.to_vec());
    }

    #[test]
    fn a_head_ends_at_its_blank_line_and_has_a_limit() {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        let send = |bytes: Vec<u8>| {
            std::thread::spawn(move || {
                let mut s = TcpStream::connect(addr).unwrap();
                let _ = s.write_all(&bytes);
            })
        };
        let t = send(b"GET / HTTP/1.1\r\nA: b\r\n\r\nearly".to_vec());
        let (s, _) = listener.accept().unwrap();
        t.join().unwrap();
        assert_eq!(read_head(&s).unwrap(), (b"GET / HTTP/1.1\r\nA: b\r\n\r\n".to_vec(), b"early".to_vec()));
        let t = send(vec![b'a'; 3 * MAX_HEAD]);
        let (s, _) = listener.accept().unwrap();
        assert!(read_head(&s).unwrap_err().to_string().contains("over"));
        t.join().unwrap();
    }
}
