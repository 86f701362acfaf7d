//! `reblend view` (the `reblend-view` binary): a Foxglove WebSocket server, fed by reblendd's
//! telemetry and lwr-sim's world, for Foxglove's 3D, Plot and Log panels.
//! It is a client like any other: it only reads the telemetry and world services, which
//! overwrite what a slow reader has not taken (iceoryx2's safe overflow), so nothing it does
//! can slow the daemon; what it missed it counts (`view_dropped` on `/reblend/loop`, and
//! its status line). A viewer slower than the view loses the oldest of its queued messages
//! in the SDK's per-client queue (`--backlog`).
//!
//! The topics and their messages are `reblend_record::foxglove`'s, the same as a
//! recording's; the URDF of the arm is served as the asset `package://reblend/lwr4plus.urdf`.

use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, bail};
use clap::Parser;
use foxglove::{ChannelBuilder, PartialMetadata, RawChannel, Schema, WebSocketServer};

use reblend_client::{Daemon, TelemetryStream};
use reblend_ipc::{self as ipc, Open, ServiceNames, Telemetry, WorldView};
use reblend_lwr::limits::JointLimits;
use reblend_record::foxglove as fx;

mod front;

/// The URDF's asset URI.
const URDF_URI: &str = "package://reblend/lwr4plus.urdf";

#[derive(Parser, Debug)]
#[command(
    name = "reblend view",
    version,
    about = "Serve a live Foxglove view of a reblendd instance (the arm, the scene, the blend) over WebSocket",
    long_about = "Serve a live Foxglove view of a reblendd instance over Foxglove's WebSocket protocol: the \
arm's frames from the measured and the commanded joints (/tf), the scene of lwr-sim's world (/scene), the \
joints against the limits, the strongest weights, the loop's latencies, the environment state, and the \
daemon's state changes and faults as a log. Open it in Foxglove with \"Open connection\" → \
ws://127.0.0.1:8765, and the layout docs/foxglove/reblend-layout.json. It waits for the daemon (and for a \
world) to appear, and reconnects when it restarts."
)]
struct Args {
    /// The reblendd instance to view.
    #[arg(long, default_value = "default")]
    instance: String,
    /// Address to listen on (127.0.0.1: this host only; the view has no authentication).
    #[arg(long, default_value = "127.0.0.1")]
    host: String,
    /// TCP port to listen on (0: any free port, printed at start).
    #[arg(long, default_value_t = 8765)]
    port: u16,
    /// Messages queued per viewer before the oldest are dropped (16 to 65536).
    #[arg(long, default_value_t = 1024)]
    backlog: usize,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    seconds: Option<f64>,
    /// reblendd's configuration, for the joint limits the plots show (default: its built-in
    /// defaults, those of a reblendd started without --config).
    #[arg(long, value_name = "PATH")]
    config: Option<PathBuf>,
    /// Write the LWR 4+'s URDF to this file ("-": standard output) and exit.
    #[arg(long, value_name = "PATH")]
    urdf: Option<PathBuf>,
}

/// How often Foxglove's SDK said a viewer's outbox was full: it then drops that viewer's
/// oldest messages, and says so (at most every 30 s) in a `tracing` event, which [`SdkLog`]
/// counts here.
static OUTBOX_FULL: AtomicU64 = AtomicU64::new(0);

/// The SDK reports through `tracing`: this subscriber writes its events from INFO up to the
/// view's log (a viewer's outbox full, a failed connection…) and counts the outbox events.
struct SdkLog;

impl tracing::Subscriber for SdkLog {
    fn enabled(&self, m: &tracing::Metadata<'_>) -> bool {
        *m.level() <= tracing::Level::INFO && m.target().starts_with("foxglove")
    }
    fn max_level_hint(&self) -> Option<tracing::level_filters::LevelFilter> {
        Some(tracing::level_filters::LevelFilter::INFO)
    }
    fn new_span(&self, _: &tracing::span::Attributes<'_>) -> tracing::span::Id {
        tracing::span::Id::from_u64(1)
    }
    fn record(&self, _: &tracing::span::Id, _: &tracing::span::Record<'_>) {}
    fn record_follows_from(&self, _: &tracing::span::Id, _: &tracing::span::Id) {}
    fn event(&self, e: &tracing::Event<'_>) {
        struct Text(String);
        impl tracing::field::Visit for Text {
            fn record_debug(&mut self, f: &tracing::field::Field, v: &dyn std::fmt::Debug) {
                use std::fmt::Write as _;
                let _ =
                    if f.name() == "message" { write!(self.0, "{v:?}") } else { write!(self.0, " {}={v:?}", f.name()) };
            }
        }
        let mut text = Text(String::new());
        e.record(&mut text);
        if text.0.starts_with("outbox for client") {
            OUTBOX_FULL.fetch_add(1, Ordering::Relaxed);
        }
        eprintln!("reblend view: Foxglove SDK {}: {}", e.metadata().level(), text.0);
    }
    fn enter(&self, _: &tracing::span::Id) {}
    fn exit(&self, _: &tracing::span::Id) {}
}

/// The advertised channels, in `fx::TOPICS` order.
struct Channels(Vec<Arc<RawChannel>>);

impl Channels {
    fn new() -> Result<Self> {
        let mut out = Vec::new();
        for (topic, name) in fx::TOPICS {
            let schema = fx::schema(name).context("a topic without a schema")?;
            let schema = Schema::new(name, "jsonschema", serde_json::to_vec(&schema)?);
            out.push(ChannelBuilder::new(topic).message_encoding("json").schema(schema).build_raw()?);
        }
        Ok(Self(out))
    }

    fn log(&self, topic: &str, msg: &impl serde::Serialize, stamp_ns: u64) {
        if let Some(c) = self.0.iter().find(|c| c.topic() == topic) {
            // The messages are plain data with string keys: their encoding cannot fail.
            let bytes = serde_json::to_vec(msg).unwrap_or_default();
            c.log_with_meta(&bytes, PartialMetadata { log_time: Some(stamp_ns) });
        }
    }
}

fn wall_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// What the view follows of the daemon: its telemetry, the last sample, and the gaps in
/// the ticks (the daemon publishes every `decimation` ticks; a larger gap is samples this
/// view missed).
struct Follow {
    _daemon: Daemon,
    stream: TelemetryStream,
    last: Option<Telemetry>,
    last_seen: Instant,
    decimation: u64,
    received: u64,
    dropped: u64,
}

impl Follow {
    fn connect(instance: &str) -> Option<Self> {
        let daemon = Daemon::connect(instance).ok()?;
        let stream = daemon.telemetry().ok()?;
        Some(Self {
            _daemon: daemon,
            stream,
            last: None,
            last_seen: Instant::now(),
            decimation: u64::MAX,
            received: 0,
            dropped: 0,
        })
    }

    /// Counts a new sample `t` in: a gap of `k` decimation periods is `k − 1` missed.
    fn count(&mut self, t: &Telemetry) {
        self.received += 1;
        self.last_seen = Instant::now();
        if let Some(b) = &self.last
            && t.tick > b.tick
        {
            let gap = t.tick - b.tick;
            self.decimation = self.decimation.min(gap);
            self.dropped += (gap / self.decimation).saturating_sub(1);
        }
    }
}

/// Publishes one telemetry sample on every telemetry topic, with one wall-clock stamp.
fn publish_telemetry(ch: &Channels, f: &Follow, t: &Telemetry, limits: &JointLimits) {
    let now = wall_ns();
    ch.log("/tf", &fx::frame_transforms(t, now), now);
    ch.log("/reblend/joints", &fx::joints(t, now, limits), now);
    ch.log("/reblend/weights", &fx::weights(t, now), now);
    ch.log("/reblend/loop", &fx::loop_stats(t, now, f.dropped), now);
    ch.log("/reblend/env_state", &fx::env_state(t, now), now);
    for line in fx::transitions(f.last.as_ref(), t, now) {
        ch.log("/reblend/log", &line, now);
    }
}

type WorldSub = (ipc::IoxNode, iceoryx2::port::subscriber::Subscriber<ipc::Iox, WorldView, ()>);

fn open_world(instance: &str) -> Option<WorldSub> {
    let node = ipc::node(&format!("reblend-view-world-{}", std::process::id())).ok()?;
    let service = ipc::world_service(&node, &ServiceNames::new(instance), Open::Existing).ok()?;
    let sub = service.subscriber_builder().buffer_size(ipc::qos::WORLD_BUFFER).create().ok()?;
    Some((node, sub))
}

fn check(a: &Args) -> Result<()> {
    if !(16..=65536).contains(&a.backlog) {
        bail!("--backlog must be from 16 to 65536 messages, got {}", a.backlog);
    }
    if let Some(s) = a.seconds
        && !(s.is_finite() && s > 0.0 && s <= 1e9)
    {
        bail!("--seconds must be positive (and at most 1e9), got {s}");
    }
    ipc::check_instance(&a.instance).map_err(|e| anyhow::anyhow!("--instance must be a daemon's: {e}"))?;
    Ok(())
}

fn main() -> std::process::ExitCode {
    match serve(Args::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("reblend view: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn serve(a: Args) -> Result<()> {
    if let Some(path) = &a.urdf {
        let text = reblend_lwr::urdf::urdf();
        if path.as_os_str() == "-" {
            std::io::stdout().write_all(text.as_bytes())?;
        } else {
            std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
        }
        return Ok(());
    }
    check(&a)?;
    let config = match &a.config {
        Some(p) => reblend_config::daemon::Config::load(p),
        None => reblend_config::daemon::Config::defaults(),
    };
    let limits = config?.limits;
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || s.store(true, Ordering::SeqCst)).context("installing the signal handler")?;

    // Only fails if a subscriber is already set, and none is.
    let _ = tracing::subscriber::set_global_default(SdkLog);
    let urdf = reblend_lwr::urdf::urdf();
    // Viewers reach the SDK's server through the front door (front.rs), which lets in those
    // that name the protocol by its old name.
    let listener = std::net::TcpListener::bind((a.host.as_str(), a.port))
        .with_context(|| format!("listening on {}:{}", a.host, a.port))?;
    // The address as bound: a port of 0 resolved, an IPv6 host in brackets.
    let bound = listener.local_addr()?;
    let server = WebSocketServer::new()
        .name(format!("reblend view of instance '{}'", a.instance))
        .bind("127.0.0.1", 0)
        .message_backlog_size(a.backlog)
        .fetch_asset_handler_blocking_fn(move |_client, uri: String| {
            if uri == URDF_URI { Ok(urdf.clone().into_bytes()) } else { Err(format!("no asset {uri}")) }
        })
        .start_blocking()
        .context("starting Foxglove's WebSocket server on a loopback port")?;
    front::serve(listener, std::net::SocketAddr::from(([127, 0, 0, 1], server.port())))
        .context("starting the view's listener thread")?;
    let channels = Channels::new()?;
    if !a.host.starts_with("127.") && a.host != "localhost" && a.host != "::1" {
        eprintln!(
            "reblend view: warning: listening on {} — the view has no authentication: whoever reaches it sees the robot",
            a.host
        );
    }
    eprintln!(
        "reblend view: instance '{}' on ws://{bound} (topics: {})",
        a.instance,
        fx::TOPICS.map(|t| t.0).join(", ")
    );
    run(&a, &stop, &channels, &server, &limits);
    server.stop().wait_blocking();
    Ok(())
}

fn run(a: &Args, stop: &AtomicBool, ch: &Channels, server: &foxglove::WebSocketServerHandle, limits: &JointLimits) {
    let end = a.seconds.map(|s| Instant::now() + Duration::from_secs_f64(s));
    let (mut follow, mut world): (Option<Follow>, Option<WorldSub>) = (None, None);
    let (mut last_try, mut last_status) = (Instant::now() - Duration::from_secs(1), Instant::now());
    let (mut said_waiting, mut world_tries, mut outbox_full) = (false, 0u64, 0u64);
    while !stop.load(Ordering::SeqCst) && end.is_none_or(|e| Instant::now() < e) {
        if last_try.elapsed() >= Duration::from_millis(500) {
            last_try = Instant::now();
            if follow.is_none() {
                follow = Follow::connect(&a.instance);
                match (&follow, said_waiting) {
                    (Some(_), _) => eprintln!("reblend view: following reblendd on instance '{}'", a.instance),
                    (None, false) => eprintln!("reblend view: waiting for reblendd on instance '{}'", a.instance),
                    _ => {}
                }
                said_waiting = follow.is_none();
            }
            // A robot without lwr-sim has no world: look again every 2 s, not every pass.
            if world.is_none() && world_tries.is_multiple_of(4) {
                world = open_world(&a.instance);
            }
            world_tries += 1;
        }
        let mut lost = false;
        if let Some(f) = &mut follow {
            loop {
                match f.stream.try_next() {
                    Ok(Some(t)) if t.schema == ipc::SCHEMA => {
                        f.count(&t);
                        publish_telemetry(ch, f, &t, limits);
                        f.last = Some(t);
                    }
                    Ok(Some(_)) => {}
                    Ok(None) => break,
                    Err(_) => {
                        lost = true;
                        break;
                    }
                }
            }
            if f.last_seen.elapsed() > Duration::from_secs(3) {
                lost = true;
            }
        }
        if lost {
            let now = wall_ns();
            ch.log("/reblend/log", &fx::log(fx::Level::Warning, "no telemetry for 3 s: reblendd stopped", now), now);
            eprintln!("reblend view: no telemetry from instance '{}' for 3 s; waiting for it again", a.instance);
            follow = None;
        }
        if let Some((_, sub)) = &world {
            let mut latest = None;
            while let Ok(Some(s)) = sub.receive() {
                latest = Some(*s.payload());
            }
            if let Some(w) = latest.filter(|w| w.check().is_ok()) {
                let now = wall_ns();
                ch.log("/scene", &fx::scene(&w, now), now);
                ch.log("/reblend/world", &fx::world(&w, now), now);
            }
        }
        let full = OUTBOX_FULL.load(Ordering::Relaxed);
        if full > outbox_full {
            outbox_full = full;
            let now = wall_ns();
            let text = format!(
                "a viewer reads too slowly: the view drops its oldest messages (more than --backlog {} queued)",
                a.backlog
            );
            ch.log("/reblend/log", &fx::log(fx::Level::Warning, &text, now), now);
        }
        if last_status.elapsed() >= Duration::from_secs(10) {
            last_status = Instant::now();
            if let Some(f) = &follow {
                eprintln!(
                    "reblend view: {} viewer(s); {} telemetry samples, {} missed (the view was late); a viewer's outbox full {outbox_full} time(s)",
                    server.client_count(),
                    f.received,
                    f.dropped
                );
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

#[cfg(test)]
mod tests {
    /// The shipped URDF is the one this build generates (`reblend view --urdf
    /// docs/foxglove/lwr4plus.urdf` writes it anew).
    #[test]
    fn the_shipped_urdf_is_the_generated_one() {
        let shipped = include_str!("../../../docs/foxglove/lwr4plus.urdf");
        assert!(shipped == reblend_lwr::urdf::urdf(), "docs/foxglove/lwr4plus.urdf is stale: regenerate it");
    }
}
