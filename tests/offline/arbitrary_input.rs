//! Every decoder of outside bytes, fed arbitrary and mutated input (RELIABILITY.md): the
//! env and command payloads (any bit pattern in shared memory), FRI frames, the daemon's
//! and the simulator's TOML configuration, model JSON, demonstration CSV and manifest.
//! None may panic; each either accepts (and then its output is valid) or names the problem.
//! The cargo-fuzz targets in `fuzz/` run the same decoders coverage-guided.

use std::path::Path;

use proptest::prelude::*;
use reblend_ipc::{self as ipc, Command, EnvUpdate, FriFrame, Request};
use reblend_lwr::fri::{Cmd, Msr};
use reblend_lwr::limits::JointLimits;
use reblend_maths::blend::WeightFilter;
use reblend_maths::learn::init::{InitMethod, initial_metric};
use reblend_maths::model::Model;
use reblend_rt::{Controller, ControllerParams, EnvSource, LoopbackLink, PreparedPolicy, RtCommand};
use reblend_sim::tasks::reach_standin;

/// A plain-old-data payload from arbitrary bytes, as a client could leave it in shared memory.
fn from_bytes<T: Copy>(bytes: &[u8]) -> T {
    assert_eq!(bytes.len(), std::mem::size_of::<T>());
    // SAFETY: T is one of the #[repr(C)] payloads, every field of which is valid for any
    // bit pattern (integers, floats, byte arrays): the IPC contract of `reblend_ipc`.
    unsafe { std::ptr::read_unaligned(bytes.as_ptr().cast::<T>()) }
}

struct One(Option<EnvUpdate>);
impl EnvSource for One {
    fn try_next(&mut self) -> Option<EnvUpdate> {
        self.0.take()
    }
}

/// Replaces a random span of `text` with `junk` (a mutation that keeps most structure).
fn mutate(text: &str, at: usize, len: usize, junk: &str) -> String {
    let b = text.as_bytes();
    let at = at % b.len();
    let end = (at + len).min(b.len());
    let mut out = Vec::with_capacity(b.len() + junk.len());
    out.extend_from_slice(&b[..at]);
    out.extend_from_slice(junk.as_bytes());
    out.extend_from_slice(&b[end..]);
    String::from_utf8_lossy(&out).into_owned()
}

fn junk() -> impl Strategy<Value = String> {
    prop_oneof![
        "[ -~]{0,12}",
        Just("nan".to_string()),
        Just("-inf".to_string()),
        Just("1e400".to_string()),
        Just("\"\"".to_string()),
        Just("[".to_string()),
        Just("]]\n[[".to_string()),
        Just("99999999999999999999".to_string()),
        Just("-1".to_string()),
        Just("\u{0}\u{fffd}é".to_string()),
    ]
}

fn config_text(path: &str) -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join(path)).unwrap()
}

fn model_json() -> String {
    let mut m = reach_standin::model().unwrap();
    m.metric = initial_metric(&m.db, InitMethod::Mds, 1001).unwrap();
    m.alpha_m = 400.0;
    let dir = std::env::temp_dir().join(format!("reblend-arb-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("model.json");
    m.save(&p).unwrap();
    let text = std::fs::read_to_string(&p).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    text
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    /// Any bit pattern in an env payload: the controller accepts or rejects it, counts it,
    /// and its setpoint stays finite and within the joint limits.
    #[test]
    fn env_payload_any_bits(bytes in proptest::collection::vec(any::<u8>(), std::mem::size_of::<EnvUpdate>())) {
        thread_local! {
            static CTL: std::cell::RefCell<Option<(Controller, LoopbackLink)>> = const { std::cell::RefCell::new(None) };
        }
        let u: EnvUpdate = from_bytes(&bytes);
        CTL.with(|c| {
            let mut c = c.borrow_mut();
            let (ctl, robot) = c.get_or_insert_with(|| {
                let mut m = reach_standin::model().unwrap();
                m.metric = initial_metric(&m.db, InitMethod::Mds, 1001).unwrap();
                m.alpha_m = 400.0;
                let p = PreparedPolicy::from_model(&m, WeightFilter::First).unwrap();
                let limits = JointLimits::lwr4(300f64.to_radians());
                let mut ctl = Controller::new(7, ControllerParams { limits, start_blend: 0.5, filter: WeightFilter::First });
                let home: Vec<f64> = reach_standin::HOME_DEG.iter().map(|d| d.to_radians()).collect();
                let mut robot = LoopbackLink::new(&home);
                assert!(ctl.command(RtCommand::Swap(Box::new(p))).0.is_ok());
                ctl.tick(1e-3, 0, &mut One(Some(EnvUpdate::new(0, 1, &[0.8, 0.6]))), &mut robot);
                assert!(ctl.command(RtCommand::Start).0.is_ok());
                (ctl, robot)
            });
            let before = ctl.telemetry().env_received;
            ctl.tick(1e-3, 2, &mut One(Some(u)), robot);
            let t = ctl.telemetry();
            assert_eq!(t.env_received, before + 1);
            assert_eq!(t.env_received, t.env_applied + t.env_rejected + t.env_superseded);
            let l = JointLimits::lwr4(300f64.to_radians());
            for (j, s) in ctl.setpoint().iter().enumerate() {
                assert!(s.is_finite() && *s >= l.pos_min[j] && *s <= l.pos_max[j], "joint {j}: {s}");
            }
            if ctl.state() == reblend_ipc::ControllerState::Done {
                assert!(ctl.command(RtCommand::Start).0.is_ok());
            }
        });
    }

    /// Any bit pattern in a command payload: decoded into a valid command or refused with a reason.
    #[test]
    fn command_payload_any_bits(bytes in proptest::collection::vec(any::<u8>(), std::mem::size_of::<Request>())) {
        let r: Request = from_bytes(&bytes);
        match r.decode() {
            Ok(Command::SetAlphaS(a)) => prop_assert!(a.is_finite() && a > 0.0 && a <= 1e3),
            Ok(Command::SetMetric(m)) => prop_assert!(m.dim() >= 1 && m.dim() <= ipc::MAX_Q),
            Ok(Command::LoadModel(p)) => prop_assert!(!p.as_os_str().is_empty()),
            Ok(_) => prop_assert_eq!(r.schema, ipc::SCHEMA),
            Err(e) => prop_assert!(!e.is_empty()),
        }
    }

    /// A valid command payload with one field scrambled.
    #[test]
    fn command_payload_near_valid(code in 0u32..12, value in any::<f64>(), dim in 0u32..12, z in proptest::collection::vec(any::<f64>(), 64), len in any::<u32>(), text in proptest::collection::vec(any::<u8>(), 256)) {
        let mut r = Request::new(ipc::CommandCode::Status);
        r.code = code;
        r.value = value;
        r.metric_dim = dim;
        r.metric.copy_from_slice(&z);
        r.text.len = len;
        r.text.bytes.copy_from_slice(&text);
        if let Ok(Command::SetMetric(m)) = r.decode() {
            prop_assert!(m.m_rows().iter().flatten().all(|v| v.is_finite()));
        }
    }

    /// FRI frames from shared memory or the wire: any bytes, any length value.
    #[test]
    fn fri_frames_any_bits(bytes in proptest::collection::vec(any::<u8>(), 0..1200), len in any::<u32>(), schema in prop_oneof![Just(ipc::SCHEMA), any::<u32>()]) {
        let mut f = FriFrame::new(&bytes);
        f.len = if len % 2 == 0 { f.len } else { len };
        f.schema = schema;
        if let Ok(frame) = f.frame() {
            let _ = Msr::decode(frame);
            let _ = Cmd::decode(frame);
        }
        let _ = Msr::decode(&bytes);
        let _ = Cmd::decode(&bytes);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 1000, ..ProptestConfig::default() })]

    /// Every duration in every config goes through this parser.
    #[test]
    fn durations_any_text(num in prop_oneof!["[0-9]{1,30}(\\.[0-9]{0,10})?", "[-+.eE0-9]{1,12}", any::<f64>().prop_map(|v| v.to_string())], unit in prop_oneof![Just("s".to_string()), Just("ms".to_string()), Just("us".to_string()), Just("µs".to_string()), Just(String::new()), "[a-z]{1,3}"]) {
        let text = format!("{num}{unit}");
        if let Ok(d) = reblend_config::parse_duration(&text) {
            prop_assert!(d.as_secs_f64().is_finite());
        }
    }

    /// reblendd's configuration: arbitrary text and mutations of the shipped file.
    #[test]
    fn daemon_config_text(at in any::<usize>(), len in 0usize..40, junk in junk(), noise in "[ -~\n]{0,200}") {
        let base = config_text("config/reblendd.toml");
        let path = Path::new("/nonexistent/reblendd.toml");
        for text in [mutate(&base, at, len, &junk), noise] {
            if let Err(e) = reblend_config::daemon::Config::from_toml(&text, path) {
                let msg = format!("{e:#}");
                prop_assert!(msg.starts_with("config /nonexistent/reblendd.toml: "), "{msg}");
            }
        }
    }

    /// lwr-sim's configuration, likewise.
    #[test]
    fn sim_config_text(at in any::<usize>(), len in 0usize..40, junk in junk(), noise in "[ -~\n]{0,200}") {
        let base = config_text("config/lwr-sim.toml");
        for text in [mutate(&base, at, len, &junk), noise] {
            if let Err(e) = reblend_sim::config::from_toml(&text) {
                prop_assert!(!e.is_empty());
            }
        }
    }

    /// Demonstration CSV and manifest: mutations of the shipped reaching demos, and noise.
    #[test]
    fn demo_csv_and_manifest_text(at in any::<usize>(), len in 0usize..40, junk in junk(), noise in "[ -~\n,]{0,300}") {
        let csv = config_text("config/reach/reach_00.csv");
        let manifest = config_text("config/reach/manifest.toml");
        let p = Path::new("x.csv");
        for text in [mutate(&csv, at, len, &junk), noise.clone()] {
            if let Ok(t) = reblend_maths::db::parse_csv(&text, p) {
                prop_assert!(t.len() >= 3);
            }
        }
        for text in [mutate(&manifest, at, len, &junk), noise] {
            if let Ok(demos) = reblend_maths::db::parse_manifest(&text, Path::new("manifest.toml")) {
                prop_assert!(demos.iter().all(|(q, _)| q.iter().all(|v| v.is_finite())));
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    /// Model JSON: mutations of a real model (the validator must catch what serde lets
    /// through: shapes, non-finite numbers, a metric that is not positive semi-definite).
    #[test]
    fn model_json_text(at in any::<usize>(), len in 0usize..20, junk in junk()) {
        thread_local! { static BASE: String = model_json(); }
        let text = BASE.with(|b| mutate(b, at, len, &junk));
        if let Ok(m) = Model::from_json(&text, Path::new("m.json")) {
            // Accepted: it must build a policy without panicking.
            let _ = m.policy(None, WeightFilter::First);
        }
    }
}
