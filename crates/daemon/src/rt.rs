//! The RT thread: real-time setup (priority, memory lock, CPU), the robot link, then [`reblend_rt::run_loop`] until shutdown.

use std::sync::Arc;
use std::sync::atomic::Ordering;

use anyhow::{Result, anyhow};
use reblend_config::daemon::{Config, CpuLatency, Link};
use reblend_ipc::MAX_DOF;
use reblend_rt::{self as rt, Controller, ControllerParams, LoopPorts, LoopSettings, LoopbackLink, RobotLink};
use reblend_sys::RtSetup;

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

    let mut robot: Box<dyn RobotLink> = match cfg.link {
        Link::Loopback => Box::new(LoopbackLink::new(&cfg.home)),
        Link::FriUdp => Box::new(
            rt::FriUdpLink::bind(cfg.fri_address, cfg.krc_address, cfg.robot_timeout)
                .map_err(|e| fail(anyhow!("binding the FRI socket {}: {e}", cfg.fri_address)))?
                .with_handshake(cfg.handshake),
        ),
        Link::Iceoryx2Board => {
            let cleaned = reblend_ipc::remove_stale_resources();
            if cleaned > 0 {
                eprintln!("reblendd: removed the stale iceoryx2 resources of {cleaned} dead node(s)");
            }
            Box::new(
                rt::board_link::link(&cfg.instance, cfg.robot_timeout, cfg.robot_spin)
                    .map_err(|e| fail(anyhow!("opening the iceoryx2 blackboard robot link: {e}")))?
                    .with_handshake(cfg.handshake),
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
