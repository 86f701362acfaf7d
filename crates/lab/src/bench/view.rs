//! The `-view` scenarios' viewer: `reblend-view` on the scenario's instance, and a client
//! that connects over Foxglove's WebSocket protocol, subscribes to every channel and reads
//! everything it is sent, as a Foxglove app with the layout open does. The scenario's
//! figures beside its twin without a viewer are the view's cost on the daemon.

use std::net::TcpStream;
use std::path::Path;
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use reblend_cli::child::{Proc, spawn_logged};
use serde_json::{Value, json};
use tungstenite::client::IntoClientRequest;
use tungstenite::{Message, WebSocket};

/// The view and its client, running.
pub(super) struct Viewer {
    view: Proc,
    stop: Arc<AtomicBool>,
    /// Messages the client received.
    pub received: Arc<AtomicU64>,
    client: std::thread::JoinHandle<Result<()>>,
}

impl Viewer {
    /// Starts `reblend-view` (beside the other binaries in `bin_dir`) on `instance` with
    /// its log in `dir`, and a client subscribed to every channel it advertises.
    pub(super) fn start(bin_dir: &Path, instance: &str, dir: &Path) -> Result<Self> {
        let log = dir.join("reblend-view.log");
        let mut view = spawn_logged(
            Command::new(bin_dir.join("reblend-view")).args(["--instance", instance, "--port", "0"]),
            None,
            &log,
        )?;
        let deadline = Instant::now() + Duration::from_secs(10);
        let port = loop {
            let text = std::fs::read_to_string(&log).unwrap_or_default();
            if let Some(p) = text.split("on ws://127.0.0.1:").nth(1).and_then(|r| r.split(' ').next()) {
                break p.parse::<u16>().context("the view's port")?;
            }
            if let Some(st) = view.exited() {
                bail!("reblend-view exited ({st}): {text}");
            }
            if Instant::now() > deadline {
                bail!("reblend-view did not start within 10 s: {text}");
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        let mut ws = connect(port)?;
        let stop = Arc::new(AtomicBool::new(false));
        let received = Arc::new(AtomicU64::new(0));
        let (s, r) = (stop.clone(), received.clone());
        let client = std::thread::Builder::new().name("bench-viewer".into()).spawn(move || {
            while !s.load(Ordering::Relaxed) {
                match ws.read() {
                    Ok(Message::Text(t)) => subscribe_all(&mut ws, &t)?,
                    Ok(Message::Binary(_)) => {
                        r.fetch_add(1, Ordering::Relaxed);
                    }
                    Ok(_) => {}
                    Err(tungstenite::Error::Io(e))
                        if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
                    Err(e) => return Err(anyhow!("the viewer's connection: {e}")),
                }
            }
            Ok(())
        })?;
        Ok(Self { view, stop, received, client })
    }

    /// Stops the client and the view; fails if the client's connection failed.
    pub(super) fn finish(mut self) -> Result<()> {
        self.stop.store(true, Ordering::Relaxed);
        let r = self.client.join().map_err(|_| anyhow!("the viewer thread panicked"))?;
        self.view.stop(libc::SIGINT, Duration::from_secs(5));
        r
    }
}

fn connect(port: u16) -> Result<WebSocket<TcpStream>> {
    let stream = TcpStream::connect(("127.0.0.1", port)).context("connecting to the view")?;
    stream.set_read_timeout(Some(Duration::from_millis(100)))?;
    let mut request = format!("ws://127.0.0.1:{port}").into_client_request()?;
    request.headers_mut().insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse()?);
    let (ws, _) = tungstenite::client(request, stream).map_err(|e| anyhow!("the WebSocket handshake: {e}"))?;
    Ok(ws)
}

/// On an `advertise`, subscribes to every channel in it.
fn subscribe_all(ws: &mut WebSocket<TcpStream>, text: &str) -> Result<()> {
    let v: Value = serde_json::from_str(text).context("a text message from the view")?;
    if v["op"] != "advertise" {
        return Ok(());
    }
    let subscriptions: Vec<Value> = v["channels"]
        .as_array()
        .map(|cs| cs.iter().map(|c| json!({ "id": c["id"], "channelId": c["id"] })).collect())
        .unwrap_or_default();
    let msg = json!({ "op": "subscribe", "subscriptions": subscriptions }).to_string();
    ws.send(Message::Text(msg.into())).map_err(|e| anyhow!("subscribing: {e}"))
}
