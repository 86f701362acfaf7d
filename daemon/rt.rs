//! The RT thread: real-time setup (priority, memory lock, CPU), the robot link (and the
//! iceoryx2 link's bridge thread), then [`reblend::rt::run_loop`] until shutdown.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Result, anyhow};
use reblend::config::daemon::{Config, CpuLatency, Link};
use reblend::ipc::MAX_DOF;
use reblend::rt::{self, Controller, ControllerParams, LoopPorts, LoopSettings, LoopbackLink, RobotLink};
use reblend::sys::RtSetup;

use crate::service::Shared;

pub fn rt_thread(cfg: Config, shared: Arc<Shared>, mut ports: LoopPorts) -> Result<()> {
    let fail = |e: anyhow::Error| {
        shared.rt_failed.store(true, Ordering::SeqCst);
        e
    };
    // Setup (allocates freely).
    let mut setup = RtSetup::apply(cfg.fifo_priority, cfg.lock_memory, cfg.cpu);
    // Held until this thread returns: the loop's lifetime.
    let _latency_hold = match cfg.cpu_dma_latency_us {
        CpuLatency::Off => None,
        CpuLatency::Hold(us) => setup.hold_cpu_latency(us),
        CpuLatency::WithFifo => setup.hold_cpu_latency_with_fifo(),
    };
    for line in &setup.report {
        eprintln!("reblendd: realtime {line}");
    }
    if setup.failed {
        if cfg.enforce {
            return Err(fail(anyhow!("a requested real-time setting failed and realtime.enforce = true")));
        }
        eprintln!("reblendd: WARNING: running without every requested real-time setting (realtime.enforce = false)");
    }

    // The iceoryx2 link's bridge thread lives exactly as long as this thread's robot link.
    let bridge_stop = Arc::new(AtomicBool::new(false));
    let mut bridge_thread = None;
    let mut robot: Box<dyn RobotLink> = match cfg.link {
        Link::Loopback => Box::new(LoopbackLink::new(&cfg.home)),
        Link::FriUdp => Box::new(
            rt::FriUdpLink::bind(cfg.fri_address, cfg.krc_address, cfg.robot_timeout)
                .map_err(|e| fail(anyhow!("binding the FRI socket {}: {e}", cfg.fri_address)))?,
        ),
        Link::Iceoryx2 => {
            let (link, ends) = rt::iox_link::link(cfg.robot_timeout).map_err(|e| fail(anyhow!(e)))?;
            // The hop is on the loop's critical path: same priority as the RT thread.
            let prio = cfg.fifo_priority;
            let setup = move || {
                let _ = RtSetup::apply(prio, false, None);
            };
            let (t, counters) = reblend::ipc::robot::spawn_bridge(
                "reblendd-robot",
                &cfg.instance,
                ends,
                cfg.robot_spin,
                setup,
                bridge_stop.clone(),
            )
            .map_err(|e| fail(anyhow!("opening the iceoryx2 robot link: {e}")))?;
            bridge_thread = Some((t, counters));
            Box::new(link)
        }
        Link::Iceoryx2Board => {
            let cleaned = reblend::ipc::remove_stale_resources();
            if cleaned > 0 {
                eprintln!("reblendd: removed the stale iceoryx2 resources of {cleaned} dead node(s)");
            }
            Box::new(
                rt::board_link::link(&cfg.instance, cfg.robot_timeout, cfg.robot_spin)
                    .map_err(|e| fail(anyhow!("opening the iceoryx2 blackboard robot link: {e}")))?,
            )
        }
    };
    let params =
        ControllerParams { limits: cfg.limits, start_blend: cfg.start_blend.as_secs_f64(), filter: cfg.filter };
    let mut ctl = Controller::new(robot.dofs().min(MAX_DOF), params);
    ctl.telemetry_mut().realtime_ok = u32::from(!setup.failed);
    let settings = LoopSettings {
        pacing: cfg.pacing,
        period_ns: cfg.period_ns(),
        warmup_ticks: cfg.warmup_ticks,
        telemetry_every: cfg.telemetry_every,
        stop_within_s: 2.0,
    };
    shared.rt_ready.store(true, Ordering::SeqCst);
    let end = rt::run_loop(&mut ctl, robot.as_mut(), &mut ports, &settings, &shared.shutdown);

    robot.release();
    bridge_stop.store(true, Ordering::SeqCst);
    if let Some((t, c)) = bridge_thread {
        let _ = t.join();
        let n = |a: &std::sync::atomic::AtomicU64| a.load(Ordering::Relaxed);
        eprintln!(
            "reblendd: iceoryx2 robot link: {} measurements forwarded, {} dropped (RT ring full), {} commands published, {} iceoryx2 errors",
            n(&c.measurements),
            n(&c.measurements_dropped),
            n(&c.commands),
            n(&c.errors)
        );
    }
    let c = robot.counters();
    if c != rt::LinkCounters::default() {
        eprintln!(
            "reblendd: robot link: {} measurements received, {} skipped for a newer one, {} rejected by the decoder, {} from others than the robot (dropped)",
            c.received, c.skipped, c.rejected, c.foreign
        );
    }
    if c.peers > 0 {
        eprintln!(
            "reblendd: blackboard robot link: {} robot(s) connected; {} allocation(s) in the notifications that \
             connected to them, counted apart from the RT count",
            c.peers, c.connect_allocations
        );
    }
    let final_tel = *ctl.telemetry();
    let allocations = if end.armed {
        format!("{} RT allocations after warm-up", final_tel.rt_allocations)
    } else {
        format!(
            "RT allocations not counted: the loop stopped after {} ticks, before loop.warmup_ticks = {}",
            end.ticks, cfg.warmup_ticks
        )
    };
    eprintln!(
        "reblendd: {} ticks, {} missed periods, env updates {} received = {} applied + {} rejected + {} superseded, {allocations}",
        final_tel.tick,
        final_tel.missed_periods,
        final_tel.env_received,
        final_tel.env_applied,
        final_tel.env_rejected,
        final_tel.env_superseded,
    );
    Ok(())
}
